#!/usr/bin/env python3
"""Inserts <UnitDefinitions>/<TypeDefinitions> into an FMU's modelDescription.xml in place.

    patch_model_description.py <fmu> '<UnitDefinitions>...</UnitDefinitions><TypeDefinitions>...'

FMI 3.0 puts them after the interface elements (ModelExchange/CoSimulation/
ScheduledExecution) and before LogCategories/DefaultExperiment/ModelVariables. Running it
twice is harmless: existing definitions are replaced.
"""
import re
import shutil
import sys
import tempfile
import zipfile

fmu, defs = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(fmu) as z:
    entries = [(i, z.read(i.filename)) for i in z.infolist()]

out = []
for info, data in entries:
    if info.filename == "modelDescription.xml":
        xml = data.decode("utf-8")
        xml = re.sub(r"<UnitDefinitions>.*?</UnitDefinitions>", "", xml, flags=re.S)
        xml = re.sub(r"<TypeDefinitions>.*?</TypeDefinitions>", "", xml, flags=re.S)
        m = re.search(r"<(LogCategories|DefaultExperiment|ModelVariables)\b", xml)
        if not m:
            sys.exit("patch_model_description: no <ModelVariables> in modelDescription.xml")
        xml = xml[: m.start()] + defs + xml[m.start():]
        data = xml.encode("utf-8")
    out.append((info, data))

with tempfile.NamedTemporaryFile(delete=False, suffix=".fmu") as tmp:
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in out:
            z.writestr(info, data)
shutil.move(tmp.name, fmu)
