"""The rig's hot path compiled with mypyc, and the pure-Python modules it is built from.

Profiling a lockstep run puts most of the rig's own time per step in a few modules: the
master's step, the two devices and the plant wrapper (`MODULES`). mypyc compiles them,
as they are written (type hints and all), into C extensions beside their sources
(`make compiled`, which calls `main`); the `.py` files stay the source of truth
and stay importable. mypyc was chosen over Cython (a second language, or annotations in
its own dialect) and C through cffi (the logic written twice): it compiles the code as it
is, and the code it cannot compile is a type error, found by the same build.

Which one is imported is decided here, before any of them is (rig/__init__.py installs the
finder): the extension when it was built from the source as it is now, else the source.
`WIPRIG_PURE=1` forces the sources (a test runs both). `describe()` says which ran.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import os
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

MODULES = ("rig.loop.master", "rig.devices.odrive", "rig.devices.xsens", "rig.plant.fmu")
PURE_ENV = "WIPRIG_PURE"  # "1": import the sources even where extensions are built
ROOT = Path(__file__).resolve().parent.parent  # where the package `rig` is
_status: dict[str, str] = {}  # module -> "compiled" | why it is the source


def pure_requested() -> bool:
    return os.environ.get(PURE_ENV, "") not in ("", "0")


def extension_of(module: str) -> Path | None:
    """The built extension of `module` beside its source, if there is one."""
    source = source_of(module)
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        candidate = source.with_suffix(suffix)
        if candidate.is_file():
            return candidate
    return None


def source_of(module: str) -> Path:
    return ROOT.joinpath(*module.split(".")).with_suffix(".py")


class _Chooser(importlib.abc.MetaPathFinder):
    """For the modules of MODULES only: their source unless a current extension may be used
    (then the normal finders, which prefer an extension, take them)."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MODULES:
            return None
        _status[fullname] = choice = choose(fullname)
        if choice == "compiled":
            return None
        return importlib.util.spec_from_file_location(fullname, source_of(fullname))


def choose(module: str) -> str:
    """ "compiled" when the module's extension may be imported, else why its source is."""
    extension = extension_of(module)
    if pure_requested():
        return f"pure Python ({PURE_ENV}=1)"
    if extension is None:
        return "pure Python (not built: make compiled)"
    if extension.stat().st_mtime < source_of(module).stat().st_mtime:
        return "pure Python (its extension is older than its source: make compiled)"
    return "compiled"


def install() -> None:
    """Put the chooser first (once), before any of MODULES is imported."""
    if not any(isinstance(f, _Chooser) for f in sys.meta_path):
        sys.meta_path.insert(0, _Chooser())


def describe() -> dict[str, str]:
    """For each of MODULES: "compiled", or why it runs as pure Python (imported or not yet)."""
    out = {}
    for module in MODULES:
        loaded = sys.modules.get(module)
        if loaded is not None:
            compiled = str(loaded.__file__).endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))
            out[module] = "compiled" if compiled else _status.get(module, "pure Python")
        else:
            out[module] = "not imported"
    return out


def summary_line() -> str:
    """One line: which hot-path modules run compiled."""
    status = describe()
    compiled = [m for m, s in status.items() if s == "compiled"]
    if len(compiled) == len(MODULES):
        return f"hot path compiled (mypyc): {', '.join(compiled)}"
    reasons = sorted({s for s in status.values() if s != "compiled"})
    return f"hot path: {len(compiled)} of {len(MODULES)} modules compiled ({', '.join(compiled) or 'none'}); " + (
        "; ".join(reasons)
    )


def build(build_dir: Path) -> list[Path]:
    """Compile MODULES with mypyc into extensions beside their sources (C files and objects
    under `build_dir`); returns the extensions. Raises ImportError without mypy, and
    whatever the compiler raises without one."""
    from mypyc.build import mypycify  # the build tool: needed only here
    from setuptools import Distribution

    here = Path.cwd()
    os.chdir(ROOT)  # mypyc names the modules by their paths from here
    try:
        paths = [str(source_of(m).relative_to(ROOT)) for m in MODULES]
        # a fresh mypy cache each time: with a cache from an earlier build of edited sources,
        # mypyc's code generator was seen to fail (ValueError in emit_undefined_attr_check)
        cache = build_dir / "mypy-cache"
        shutil.rmtree(cache, ignore_errors=True)
        options = ["--ignore-missing-imports", "--follow-imports=silent", f"--cache-dir={cache}", *paths]
        extensions = mypycify(options, opt_level="3", separate=True, target_dir=str(build_dir / "c"))
        dist = Distribution({"name": "wiprig-compiled", "ext_modules": extensions})
        command = dist.get_command_obj("build_ext")
        command.inplace = True  # type: ignore[attr-defined]
        command.build_temp = str(build_dir / "temp")  # type: ignore[attr-defined]
        dist.run_command("build_ext")
    finally:
        os.chdir(here)
    built = [e for m in MODULES if (e := extension_of(m)) is not None]
    for extension in built:  # build_ext leaves an unchanged shim (the code is in *__mypyc*.so) with
        extension.touch()  # its old time, which would read as older than an edited source
    return built


def remove() -> None:
    """Delete the built extensions (and mypyc's per-module support libraries) of MODULES."""
    for module in MODULES:
        source = source_of(module)
        for built in source.parent.glob(f"{source.stem}*.so"):
            built.unlink()


def main(build_dir: Path = ROOT / "build" / "mypyc") -> int:
    """Build (what `make compiled` runs), or say why not and leave the sources alone: exit 0
    either way, the rig runs without the extensions, only slower."""
    try:
        built = build(build_dir.resolve())
    except (SystemExit, Exception) as e:  # noqa: BLE001 - no mypy, no compiler, a type error: fall back
        remove()  # a half-built set is not mixed with the sources
        print(f"rig.compiled: not built ({type(e).__name__}: {e}); the rig runs as pure Python")
        return 0
    print(f"rig.compiled: built {len(built)} of {len(MODULES)} modules with mypyc: {', '.join(MODULES)}")
    return 0
