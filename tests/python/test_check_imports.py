"""tests/check_imports.py, the test command's import-graph stage: a library depending on a binary
package and an import cycle of more than two files are named; what is allowed passes."""

import importlib.util
import sys
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "check_imports", Path(__file__).resolve().parent.parent / "check_imports.py"
)
check_imports = importlib.util.module_from_spec(_spec)
sys.modules["check_imports"] = check_imports  # dataclasses look their module up there
_spec.loader.exec_module(check_imports)


def write(root: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)


def pkg(name: str, deps: str = "", dev: str = "") -> str:
    return f'[package]\nname = "{name}"\nversion = "0.1.0"\n\n[dependencies]\n{deps}\n[dev-dependencies]\n{dev}\n'


# A tree with one violation of each kind, beside the allowed shapes that resemble them.
TREE = {
    "Cargo.toml": '[workspace]\nmembers = ["crates/*", "app", "tests"]\n',
    # (a) a library depending on the binary package `app`
    "crates/lib-up/Cargo.toml": pkg("lib-up", 'app = { path = "../../app" }\n'),
    "crates/lib-up/src/lib.rs": "",
    # allowed: the binary package only as a dev-dependency; a library with a tool in src/bin
    "crates/lib-dev/Cargo.toml": pkg("lib-dev", 'lib-tool = { path = "../lib-tool" }\n', 'app = { path = "../../app" }\n'),
    "crates/lib-dev/src/lib.rs": "",
    "crates/lib-tool/Cargo.toml": pkg("lib-tool"),
    "crates/lib-tool/src/lib.rs": "",
    "crates/lib-tool/src/bin/tool.rs": "fn main() {}\n",
    # allowed: a test harness package depends on the binary package
    "tests/Cargo.toml": pkg("harness", 'app = { path = "../app" }\n'),
    "tests/src/lib.rs": "",
    # (b) app's library: x -> y -> z -> x (z imports x through the facade's re-export), and a
    # two-file cycle p <-> q that is allowed; a comment and a string naming crate:: are no
    # imports, an inline test module's super:: stays in its file.
    "app/Cargo.toml": pkg("app"),
    "app/src/main.rs": "fn main() { app::run(); }\n",
    "app/src/lib.rs": "mod x;\nmod y;\npub mod z;\nmod p;\nmod q;\nmod leaf;\npub use x::X;\npub fn run() {}\n",
    "app/src/x.rs": "use crate::y::Y;\npub struct X(pub Y);\n",
    "app/src/y.rs": "pub struct Y(pub crate::z::inner::Z);\n",
    "app/src/z.rs": "pub mod inner;\n",
    "app/src/z/inner.rs": "use crate::X;\npub struct Z;\npub fn f(_: &X) {}\n",
    "app/src/p.rs": "use super::q::Q;\n// crate::leaf::L in a comment\npub struct P;\npub fn g(_: Q) { let _ = \"crate::leaf::L\"; }\n",
    "app/src/q.rs": "pub struct Q;\npub fn h(_: super::p::P) {}\n#[cfg(test)]\nmod tests {\n    use super::*;\n}\n",
    "app/src/leaf.rs": "pub struct L;\n",
}


def test_each_violation_is_named_and_the_allowed_shapes_pass(tmp_path, capsys):
    write(tmp_path, TREE)
    assert check_imports.main([str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "library lib-up depends on binary package app" in out, out
    assert "lib-dev depends" not in out and "harness depends" not in out, out
    assert "app (app/src/lib.rs): import cycle of 3 files: app/src/x.rs, app/src/y.rs, app/src/z/inner.rs" in out, out
    assert "app/src/z/inner.rs:1 -> app/src/x.rs (crate::X)" in out, out
    assert "p.rs" not in out and "leaf.rs" not in out, out
    assert out.strip().endswith("0 known cycles, 2 violations"), out


def test_the_allow_list_is_exact(tmp_path, capsys):
    write(tmp_path, TREE)
    (tmp_path / "crates/lib-up/Cargo.toml").write_text(pkg("lib-up"))
    heading = "app (app/src/lib.rs): import cycle of 3 files: app/src/x.rs, app/src/y.rs, app/src/z/inner.rs"
    (tmp_path / "tests/check_imports.allow").write_text(f"# open\n{heading}\n")
    assert check_imports.main([str(tmp_path)]) == 0, capsys.readouterr().out
    # The cycle broken (y no longer imports z): the stale line fails.
    (tmp_path / "app/src/y.rs").write_text("pub struct Y;\n")
    assert check_imports.main([str(tmp_path)]) == 1
    assert "no such cycle any more" in capsys.readouterr().out


def test_the_repository_has_no_new_violation():
    assert check_imports.main([]) == 0
