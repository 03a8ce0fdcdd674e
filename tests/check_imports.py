#!/usr/bin/env python3
"""The import graph of the workspace, checked (docs/design.md "Crates, one per concept"):

(a) no library crate depends on a binary package outside its dev-dependencies. A binary
    package is one whose own program is `src/main.rs` (target-rt, plant-emulator, ...): its
    library exists for that program and its tests. A library's helper tool in `src/bin/`
    (rig-can's rigcan) does not make it one. The test harnesses (packages under `tests/` and
    `fuzz/`) are test code in package form and may depend on anything, as dev-dependencies may.
(b) no import cycle of more than two files inside one crate: the strongly connected components
    of the file graph whose edges are the `use` items and the `crate::` / `super::` / `self::` /
    child-module paths of each file (resolved through `use` re-exports to the file that defines
    the item; `mod` declarations build the tree and are not edges).

    python3 tests/check_imports.py [ROOT]

Exits 1 and names each violation (the dependency, or the files of a cycle and the imports that
close it). The cycles still open are listed in ROOT/tests/check_imports.allow, each line the
cycle's heading exactly as printed: a listed cycle is printed as known, a new or changed one
fails, and so does a listed one that is gone (take it off the list). Python 3.11 standard
library only.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HARNESS_DIRS = ("tests", "fuzz")
SKIP_DIRS = {"target", ".git", "node_modules", "third_party", ".venv"}
MAX_CYCLE = 2


# ---- packages ---------------------------------------------------------------------------


@dataclass
class Package:
    name: str
    dir: Path
    manifest: dict
    lib: Path | None = None
    bins: list[Path] = field(default_factory=list)
    roots: list[Path] = field(default_factory=list)

    def rel(self, root: Path) -> str:
        return str(self.dir.relative_to(root)) or "."


def manifests(root: Path) -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "ls-files", "--cached", "--others", "--exclude-standard"],
            capture_output=True, text=True, check=True,
        ).stdout.split("\n")
        found = [root / p for p in out if p == "Cargo.toml" or p.endswith("/Cargo.toml")]
    except (OSError, subprocess.CalledProcessError):
        found = []
        for d, dirs, files in os.walk(root):
            dirs[:] = [x for x in dirs if x not in SKIP_DIRS]
            if "Cargo.toml" in files:
                found.append(Path(d) / "Cargo.toml")
    return sorted(p for p in found if not (set(p.relative_to(root).parts[:-1]) & SKIP_DIRS) and p.exists())


def load_package(path: Path) -> Package | None:
    try:
        m = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as e:
        print(f"{path}: unreadable manifest: {e}")
        return None
    pkg = m.get("package")
    if not isinstance(pkg, dict) or "name" not in pkg:
        return None
    d = path.parent
    p = Package(pkg["name"], d, m)
    lib = m.get("lib", {})
    lib_path = d / lib.get("path", "src/lib.rs")
    if lib_path.exists():
        p.lib = lib_path
    for b in m.get("bin", []):
        if "path" in b:
            p.bins.append(d / b["path"])
        elif (d / "src/bin" / f"{b.get('name', '')}.rs").exists():
            p.bins.append(d / "src/bin" / f"{b['name']}.rs")
        elif (d / "src/main.rs").exists():
            p.bins.append(d / "src/main.rs")
    if pkg.get("autobins", True):
        if (d / "src/main.rs").exists():
            p.bins.append(d / "src/main.rs")
        p.bins += sorted((d / "src/bin").glob("*.rs"))
        p.bins += sorted((d / "src/bin").glob("*/main.rs"))
    p.bins = sorted(set(p.bins))
    p.roots = ([p.lib] if p.lib else []) + p.bins
    for kind, auto in (("test", "tests"), ("example", "examples"), ("bench", "benches")):
        p.roots += [d / t["path"] for t in m.get(kind, []) if "path" in t]
        p.roots += sorted((d / auto).glob("*.rs"))
        p.roots += sorted((d / auto).glob("*/main.rs"))
    p.roots = [r for r in dict.fromkeys(p.roots) if r.exists()]
    return p


def is_binary_package(p: Package) -> bool:
    return (p.dir / "src/main.rs") in p.bins


def is_harness(p: Package, root: Path) -> bool:
    parts = p.dir.relative_to(root).parts
    return bool(parts) and parts[0] in HARNESS_DIRS


def normal_deps(p: Package) -> dict[str, str]:
    """The package names of the dependencies a build of the package's own targets uses (not
    dev-dependencies), keyed by package name, valued by the table they were found in."""
    tables: list[tuple[str, dict]] = []
    for t in ("dependencies", "build-dependencies"):
        tables.append((t, p.manifest.get(t, {})))
    for cfg, v in p.manifest.get("target", {}).items():
        for t in ("dependencies", "build-dependencies"):
            tables.append((f"target.{cfg}.{t}", v.get(t, {})))
    out: dict[str, str] = {}
    for where, deps in tables:
        for key, spec in deps.items():
            name = spec.get("package", key) if isinstance(spec, dict) else key
            out.setdefault(name, where)
    return out


def check_packages(packages: list[Package], root: Path) -> list[str]:
    by_name = {p.name: p for p in packages}
    errors = []
    for p in packages:
        if p.lib is None or is_binary_package(p) or is_harness(p, root):
            continue
        for dep, where in sorted(normal_deps(p).items()):
            q = by_name.get(dep)
            if q is not None and is_binary_package(q):
                errors.append(
                    f"{p.rel(root)}/Cargo.toml: library {p.name} depends on binary package "
                    f"{q.name} ({q.rel(root)}) in [{where}]: a library arrow runs up to a binary"
                )
    return errors


# ---- Rust sources -----------------------------------------------------------------------

TOKEN = re.compile(
    r"""(?P<ws>\s+)
    |(?P<lc>//[^\n]*)
    |(?P<bc>/\*)
    |(?P<raw>b?r(?P<hashes>\#*)")
    |(?P<str>b?"(?:[^"\\]|\\.)*")
    |(?P<chr>b?'(?:[^'\\\n]|\\(?:x[0-9a-fA-F]{2}|u\{[0-9a-fA-F]{1,6}\}|.))')
    |(?P<ident>r\#[A-Za-z_]\w*|[A-Za-z_]\w*)
    |(?P<path>::)
    |(?P<num>\d[\w.]*)
    |(?P<lt>'[A-Za-z_]\w*)
    |(?P<p>.)""",
    re.X | re.S,
)


def tokens(text: str) -> list[tuple[str, str, int]]:
    """(kind, text, line) of a Rust source without comments; strings become ("str", value)."""
    out = []
    i, line, n = 0, 1, len(text)
    while i < n:
        m = TOKEN.match(text, i)
        if m is None:  # unreachable: `.` matches any character
            break
        kind = m.lastgroup if m.lastgroup != "hashes" else "raw"
        if m.group("raw") is not None:
            end = text.find('"' + m.group("hashes"), m.end())
            end = n if end < 0 else end + 1 + len(m.group("hashes"))
            s = text[i:end]
            out.append(("str", s, line))
            line += s.count("\n")
            i = end
            continue
        if kind == "bc":
            depth, j = 1, m.end()
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            line += text.count("\n", i, j)
            i = j
            continue
        s = m.group(0)
        if kind == "str":
            out.append(("str", s[s.index('"') + 1 : -1], line))
        elif kind in ("ident", "path", "num", "lt", "p", "chr"):
            out.append((kind, s, line))
        line += s.count("\n")
        i = m.end()
    return out


@dataclass
class Module:
    file: Path
    dir: Path  # where its `mod x;` children live
    uses: dict[str, list[tuple[str, ...]]] = field(default_factory=dict)  # name -> raw path
    globs: list[tuple[str, ...]] = field(default_factory=list)
    items: set[str] = field(default_factory=set)
    children: set[str] = field(default_factory=set)


@dataclass
class Ref:
    module: tuple[str, ...]
    path: tuple[str, ...]
    file: Path
    line: int


def use_tree(toks, i, prefix):
    """Parses a use tree at toks[i]; returns (list of (path, alias or '*'), next index)."""
    out = []
    segs = list(prefix)
    while i < len(toks):
        k, t, _ = toks[i]
        if t == "{":
            i += 1
            while i < len(toks) and toks[i][1] != "}":
                sub, i = use_tree(toks, i, segs)
                out += sub
                if i < len(toks) and toks[i][1] == ",":
                    i += 1
            return out, i + 1
        if t == "*":
            out.append((tuple(segs), "*"))
            return out, i + 1
        if k == "ident":
            segs.append(t)
            i += 1
            if i < len(toks) and toks[i][0] == "path":
                i += 1
                continue
            alias = segs[-1]
            if i + 1 < len(toks) and toks[i][1] == "as":
                alias = toks[i + 1][1]
                i += 2
            if segs[-1] == "self" and len(segs) > 1:
                segs.pop()
                alias = segs[-1] if alias == "self" else alias
            out.append((tuple(segs), alias))
            return out, i
        if k == "path":  # leading `::`
            i += 1
            continue
        return out, i
    return out, i


ITEM_KW = {"fn", "struct", "enum", "trait", "type", "const", "static", "union", "macro_rules"}


class Crate:
    def __init__(self, root_file: Path):
        self.root_file = root_file
        self.modules: dict[tuple[str, ...], Module] = {}
        self.refs: list[Ref] = []
        self.missing: list[str] = []
        self.load(root_file, (), root_file.parent)

    def load(self, file: Path, modpath: tuple[str, ...], mod_dir: Path):
        try:
            text = file.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            self.missing.append(f"{file}: {e}")
            return
        if modpath in self.modules:
            return
        toks = tokens(text)
        self.modules[modpath] = Module(file, mod_dir)
        # (modpath, brace depth of its body)
        stack: list[tuple[tuple[str, ...], int, Path]] = [(modpath, 0, mod_dir)]
        depth = 0
        path_attr: str | None = None
        i = 0
        while i < len(toks):
            k, t, line = toks[i]
            cur, body, cdir = stack[-1]
            mod = self.modules[cur]
            if t == "#" and i + 3 < len(toks) and toks[i + 1][1] == "[" and toks[i + 2][1] == "path":
                if toks[i + 3][1] == "=" and i + 4 < len(toks) and toks[i + 4][0] == "str":
                    path_attr = toks[i + 4][1]
            if t == "{":
                depth += 1
            elif t == "}":
                depth -= 1
                if len(stack) > 1 and depth < stack[-1][1]:
                    stack.pop()
            elif k == "ident" and t == "mod" and i + 2 < len(toks) and toks[i + 1][0] == "ident":
                name = toks[i + 1][1].removeprefix("r#")
                nxt = toks[i + 2][1]
                if depth == body:
                    mod.children.add(name)
                if nxt == ";":
                    child = cur + (name,)
                    if path_attr is not None:
                        f = cdir / path_attr
                        self.load(f, child, f.parent)
                    else:
                        cands = [cdir / f"{name}.rs", cdir / name / "mod.rs"]
                        f = next((c for c in cands if c.exists()), None)
                        if f is None:
                            self.missing.append(f"{file}:{line}: mod {name}: no file")
                        else:
                            self.load(f, child, f.parent / name if f.name != "mod.rs" else f.parent)
                    path_attr = None
                    i += 3
                    continue
                if nxt == "{":
                    child = cur + (name,)
                    self.modules.setdefault(child, Module(file, cdir / name))
                    depth += 1
                    stack.append((child, depth, cdir / name))
                    path_attr = None
                    i += 3
                    continue
            elif k == "ident" and t == "use" and (i == 0 or toks[i - 1][1] != "$"):
                items, j = use_tree(toks, i + 1, [])
                # A re-export (`pub use`) is the module's facade, not a use of its own: importers
                # are resolved through it to the defining file, and it adds no edge itself.
                reexport = i > 0 and (
                    toks[i - 1][1] == "pub"
                    or (toks[i - 1][1] == ")" and any(x[1] == "pub" for x in toks[max(0, i - 6) : i]))
                )
                for segs, alias in items:
                    if depth == body:
                        if alias == "*":
                            mod.globs.append(segs)
                        elif alias != "_":
                            mod.uses.setdefault(alias, []).append(segs)
                    if not reexport:
                        self.refs.append(Ref(cur, segs, file, line))
                i = j
                continue
            elif k == "ident" and t in ITEM_KW and depth == body and i + 1 < len(toks):
                n = toks[i + 1] if t != "macro_rules" else (toks[i + 2] if i + 2 < len(toks) else toks[i + 1])
                if n[0] == "ident":
                    mod.items.add(n[1])
            elif k == "ident" and i + 1 < len(toks) and toks[i + 1][0] == "path":
                prev = toks[i - 1][1] if i else ""
                prev2 = toks[i - 2][1] if i > 1 else ""
                if prev not in ("::", "$") and not (prev == "in" and prev2 == "("):
                    segs = [t]
                    j = i + 1
                    while j + 1 < len(toks) and toks[j][0] == "path" and toks[j + 1][0] == "ident":
                        segs.append(toks[j + 1][1])
                        j += 2
                    # Filtered in `absolute`: a child module's or an imported name's paths count.
                    self.refs.append(Ref(cur, tuple(segs), file, line))
                    i = j
                    continue
            i += 1

    def absolute(self, module: tuple[str, ...], segs: tuple[str, ...]) -> tuple[str, ...] | None:
        if not segs:
            return None
        if segs[0] == "crate":
            return segs[1:]
        base = list(module)
        k = 0
        while k < len(segs) and segs[k] in ("super", "self"):
            if segs[k] == "super":
                if not base:
                    return None
                base.pop()
            k += 1
        if k:
            return tuple(base) + segs[k:]
        mod = self.modules.get(module)
        if mod is None:
            return None
        if segs[0] in mod.children:
            return tuple(module) + segs
        if segs[0] in mod.uses and len(segs) > 1:
            for target in mod.uses[segs[0]]:
                if target and target[0] != segs[0]:
                    a = self.absolute(module, target)
                    if a is not None:
                        return a + segs[1:]
        return None  # an extern crate or std

    def resolve(self, path: tuple[str, ...], seen=None) -> Path | None:
        """The file that defines what `path` (absolute in this crate) names."""
        seen = seen or set()
        if path in seen or len(seen) > 16:
            return None
        seen.add(path)
        k = len(path)
        while k > 0 and path[:k] not in self.modules:
            k -= 1
        mod = self.modules.get(path[:k])
        if mod is None:
            return None
        if k == len(path):
            return mod.file
        name = path[k]
        if name in mod.items or name in mod.children:
            return mod.file if name not in mod.children else self.resolve(path[: k + 1], seen)
        targets = mod.uses.get(name, [])
        inside = [a for a in (self.absolute(path[:k], t) for t in targets) if a is not None]
        for a in inside:
            f = self.resolve(a + path[k + 1 :], seen)
            if f is not None:
                return f
        if targets and not inside:
            return None  # a name this module imports from another crate
        for g in mod.globs:
            a = self.absolute(path[:k], g)
            if a is not None and a in self.modules:
                gm = self.modules[a]
                if name in gm.items or name in gm.uses or name in gm.children:
                    f = self.resolve(a + path[k:], seen)
                    if f is not None:
                        return f
        return mod.file

    def edges(self) -> dict[Path, dict[Path, tuple[int, str]]]:
        """file -> imported file -> (line, path) of the first import."""
        out: dict[Path, dict[Path, tuple[int, str]]] = {m.file: {} for m in self.modules.values()}
        for r in self.refs:
            a = self.absolute(r.module, r.path)
            if a is None:
                continue
            f = self.resolve(a)
            if f is not None and f != r.file:
                out.setdefault(r.file, {}).setdefault(f, (r.line, "::".join(r.path)))
        return out


def sccs(graph: dict[Path, dict[Path, object]]) -> list[list[Path]]:
    """Tarjan's strongly connected components (iterative)."""
    index: dict[Path, int] = {}
    low: dict[Path, int] = {}
    on: set[Path] = set()
    stack: list[Path] = []
    out = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, {}))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.get(w, {})))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                out.append(sorted(comp))
    return out


def check_cycles(packages: list[Package], root: Path) -> tuple[list[str], list[str]]:
    errors, notes = [], []
    seen_roots: set[Path] = set()
    for p in packages:
        for r in p.roots:
            if r in seen_roots:
                continue
            seen_roots.add(r)
            c = Crate(r)
            notes += c.missing
            g = c.edges()
            for comp in sccs(g):
                if len(comp) <= MAX_CYCLE:
                    continue
                rel = lambda f: str(f.relative_to(root)) if f.is_relative_to(root) else str(f)
                lines = [
                    f"{p.name} ({rel(r)}): import cycle of {len(comp)} files: "
                    + ", ".join(rel(f) for f in comp)
                ]
                members = set(comp)
                for f in comp:
                    for t, (line, path) in sorted(g.get(f, {}).items()):
                        if t in members:
                            lines.append(f"    {rel(f)}:{line} -> {rel(t)} ({path})")
                errors.append("\n".join(lines))
    return errors, notes


def allowed(root: Path) -> list[str]:
    f = root / "tests" / "check_imports.allow"
    if not f.exists():
        return []
    lines = (l.strip() for l in f.read_text(encoding="utf-8").splitlines())
    return [l for l in lines if l and not l.startswith("#")]


def main(argv: list[str]) -> int:
    root = Path(argv[0]).resolve() if argv else ROOT
    packages = [p for p in map(load_package, manifests(root)) if p is not None]
    errors = check_packages(packages, root)
    cyc, notes = check_cycles(packages, root)
    allow = allowed(root)
    known = [c for c in cyc if c.split("\n")[0] in allow]
    errors += [c for c in cyc if c not in known]
    found = {c.split("\n")[0] for c in cyc}
    errors += [f"tests/check_imports.allow: {a}: no such cycle any more (remove the line)" for a in allow if a not in found]
    for n in notes:
        print(f"note: {n}")
    for k in known:
        print("known (tests/check_imports.allow): " + k.split("\n")[0])
    for e in errors:
        print(e)
    crates = sum(len(p.roots) for p in packages)
    print(
        f"check_imports: {len(packages)} packages, {crates} crates, {len(known)} known cycles, "
        f"{len(errors)} violations"
    )
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
