#!/usr/bin/env python3
"""Zips an FMI 3.0 FMU: modelDescription.xml and the built library as
binaries/x86_64-linux/<model identifier>.so (what cargo-fmi's bundle did, without a
packaging tool to build). Deterministic: fixed timestamps, fixed order.

    bundle.py <out.fmu> <modelDescription.xml> <lib.so> <model identifier>
"""
import sys
import zipfile

out, md, lib, ident = sys.argv[1:5]
STAMP = (1980, 1, 1, 0, 0, 0)


def add(z, name, data):
    info = zipfile.ZipInfo(name, STAMP)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    z.writestr(info, data)


with open(md, "rb") as f:
    md_bytes = f.read()
with open(lib, "rb") as f:
    lib_bytes = f.read()
with zipfile.ZipFile(out, "w") as z:
    add(z, "modelDescription.xml", md_bytes)
    add(z, f"binaries/x86_64-linux/{ident}.so", lib_bytes)
