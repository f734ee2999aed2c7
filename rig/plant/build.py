"""Build the plant FMUs (FMI 2.0 and FMI 3.0, each Model Exchange + Co-Simulation) from `fmu/`.

Each FMU is assembled in a temporary folder: the generated `variables.h`,
modelDescription.xml (and, for FMI 3, sources/buildDescription.xml), the C
sources and FMI headers, and documentation/index.html. The binary is compiled
from that `sources/` folder itself, so every FMU proves that its sources are
complete. Warnings are errors. Nothing generated is written into `fmu/src`.

A build is skipped when the FMU exists and a digest of everything that goes
into it (files, compiler command and version) is unchanged; the digest is the
FMU archive's ZIP comment, so that no stamp file lands next to it (or in a wheel).

    wiprig build-fmu [--out DIR]
"""

from __future__ import annotations

import ctypes
import hashlib
import html
import os
import platform
import re
import shlex
import subprocess
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from rig.errors import PlantError
from rig.plant.header import variables_header
from rig.plant.model_description import (
    FMI2_SOURCES,
    FMI3_SOURCES,
    LOG_CATEGORIES,
    fmi2_model_description,
    fmi3_build_description,
    fmi3_model_description,
)
from rig.plant.resources import FMU_NAMES, REPO
from rig.plant.variables import ModelInfo, load_model_info

FMU_DIR = REPO / "fmu"
DEFAULT_OUT = REPO / "build"

HEADERS = ("model.h", "instance.h")  # variables.h is generated
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-Wall", "-Wextra", "-Werror", "-fvisibility=hidden")
LIBS = ("-lm",)


@dataclass(frozen=True)
class _Standard:
    version: int
    sources: tuple[str, ...]
    fmi_headers: tuple[str, ...]
    functions_header: str  # declares every function of the API, which the binary must export
    export_macro: str


_STANDARDS = (
    _Standard(
        2,
        FMI2_SOURCES,
        ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
        "fmi2Functions.h",
        "FMI2_Export",
    ),
    _Standard(
        3,
        FMI3_SOURCES,
        ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
        "fmi3Functions.h",
        "FMI3_Export",
    ),
)


def _binary_folder(version: int) -> str:
    """binaries/ subfolder for this host. FMI 2 names no aarch64 folder; fmpy looks in linux64 there."""
    system, machine = platform.system(), platform.machine().lower()
    if system != "Linux" or machine not in ("x86_64", "amd64", "aarch64", "arm64"):
        raise PlantError(
            f"building the FMU binaries on {system}/{machine} is not supported: see the FMU's documentation"
        )
    if version == 2:
        return "linux64"
    return "x86_64-linux" if machine in ("x86_64", "amd64") else "aarch64-linux"


def _compiler() -> list[str]:
    return shlex.split(os.environ.get("CC", "gcc"))


def _compiler_version(cc: list[str]) -> str:
    try:
        return subprocess.run([*cc, "--version"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        raise PlantError(f"no working C compiler {' '.join(cc)!r} (set CC): {e}") from e


def _files(std: _Standard, info: ModelInfo) -> dict[str, bytes]:
    """Every file of the FMU except the binary, by path inside the archive."""
    src, include = FMU_DIR / "src", FMU_DIR / "include"
    files: dict[str, bytes] = {}
    for name in std.sources + HEADERS:
        files[f"sources/{name}"] = (src / name).read_bytes()
    for name in std.fmi_headers:
        files[f"sources/{name}"] = (include / name).read_bytes()
    files["sources/variables.h"] = variables_header(info).encode()
    if std.version == 2:
        files["modelDescription.xml"] = fmi2_model_description(info, std.sources).encode()
    else:
        files["modelDescription.xml"] = fmi3_model_description(info).encode()
        files["sources/buildDescription.xml"] = fmi3_build_description(info, std.sources).encode()
    files["documentation/index.html"] = documentation(info, std.version, std.sources).encode()
    return files


def _digest(files: dict[str, bytes], command: list[str], compiler_version: str) -> str:
    h = hashlib.sha256()
    for part in (" ".join(command), compiler_version):
        h.update(part.encode() + b"\0")
    for name in sorted(files):
        h.update(name.encode() + b"\0" + hashlib.sha256(files[name]).digest())
    return h.hexdigest()


def _exported_functions(header: str, macro: str) -> list[str]:
    return re.findall(rf"^\s*{macro}\s+\w+TYPE\s+(\w+)\s*;", header, flags=re.MULTILINE)


def _check_exports(library: Path, std: _Standard, header: str) -> None:
    """A missing definition links fine into a shared library; catch it here instead of in an importer."""
    lib = ctypes.CDLL(str(library))
    names = _exported_functions(header, std.export_macro)
    if not names:
        raise PlantError(f"no function declarations found in {std.functions_header}")
    missing = [n for n in names if not hasattr(lib, n)]
    if missing:
        raise PlantError(f"{library.name} does not export {', '.join(missing)}")


def _stored_digest(fmu: Path) -> str | None:
    try:
        with zipfile.ZipFile(fmu) as zf:
            return zf.comment.decode()
    except (OSError, zipfile.BadZipFile, UnicodeDecodeError):
        return None


def _write_zip(path: Path, files: dict[str, bytes], digest: str) -> None:
    """Deterministic archive (sorted, fixed timestamps), written atomically."""
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.comment = digest.encode()
        for name in sorted(files):
            entry = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            entry.external_attr = 0o644 << 16
            entry.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(entry, files[name])
    os.replace(tmp, path)


def _build(std: _Standard, info: ModelInfo, out_dir: Path, cc: list[str], compiler_version: str) -> Path:
    fmu = out_dir / FMU_NAMES[std.version]
    files = _files(std, info)
    library = f"binaries/{_binary_folder(std.version)}/{info.name}.so"
    command = [*cc, *CFLAGS, "-I", "sources", "-o", library, *(f"sources/{s}" for s in std.sources), *LIBS]
    digest = _digest(files, command, compiler_version)
    if _stored_digest(fmu) == digest:
        fmu.touch()  # up to date, and so for make's timestamps too
        return fmu

    with tempfile.TemporaryDirectory(prefix=f"fmu{std.version}-") as tmp:
        root = Path(tmp)
        for name, content in files.items():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            (root / name).write_bytes(content)
        (root / library).parent.mkdir(parents=True)
        result = subprocess.run(command, cwd=root, capture_output=True, text=True, check=False)
        if result.returncode != 0 or result.stderr.strip():
            raise PlantError(f"compiling the FMI {std.version} binary failed:\n$ {' '.join(command)}\n{result.stderr}")
        _check_exports(root / library, std, files[f"sources/{std.functions_header}"].decode())
        files[library] = (root / library).read_bytes()

    out_dir.mkdir(parents=True, exist_ok=True)
    _write_zip(fmu, files, digest)
    return fmu


def build_fmus(out_dir: Path | str | None = None) -> dict[str, Path]:
    """Build both FMUs into out_dir (default: build/ in the repository); returns {"fmi2": path, "fmi3": path}."""
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT
    info = load_model_info(FMU_DIR / "variables.toml")
    cc = _compiler()
    version = _compiler_version(cc)
    return {f"fmi{std.version}": _build(std, info, out, cc, version) for std in _STANDARDS}


# ---------------------------------------------------------------------------
# documentation/index.html


def _variable_rows(info: ModelInfo) -> str:
    rows = []
    for v in info.variables:
        kind = v.kind
        if v.kind == "parameter":
            kind += " (tunable)" if v.tunable else " (fixed)"
        if v.state:
            kind += ", state"
        if v.start is None:
            start = ""
        elif isinstance(v.start, bool):
            start = "true" if v.start else "false"
        else:
            start = f"{v.start:g}"
        cells = (
            v.name,
            str(v.vr),
            kind,
            "Boolean" if v.type == "boolean" else "Real",
            v.unit or "",
            start,
            v.description,
        )
        rows.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
    return "\n".join(rows)


def documentation(info: ModelInfo, fmi_version: int, sources: tuple[str, ...]) -> str:
    e = html.escape
    name = e(info.name)
    msvc_files = " ".join(f"sources\\{s}" for s in sources)
    fmu_name = e(FMU_NAMES[fmi_version])
    compile_aarch64 = (
        f"aarch64-linux-gnu-gcc -std=c99 -O2 -fPIC -shared -I sources -o binaries/{{folder}}/{name}.so \\\n"
        f"    {' '.join(f'sources/{s}' for s in sources)} -lm"
    )
    if fmi_version == 2:
        folders = (
            "<code>binaries/linux64</code>, <code>binaries/win64</code>, <code>binaries/darwin64</code>. "
            "FMI 2.0 names folders for x86 only; importers that run on 64-bit ARM Linux (fmpy among them) "
            "look in <code>binaries/linux64</code> there too, so an aarch64 binary replaces the x86-64 one, "
            "in a copy of the FMU made for the board"
        )
        example = (
            f"unzip {fmu_name} -d {name}\ncd {name}\n{compile_aarch64.format(folder='linux64')}\n"
            f"zip -r ../{name}-aarch64.fmu ."
        )
        fmpy_build = "the file list is in modelDescription.xml (<code>SourceFiles</code>)"
    else:
        folders = (
            "<code>binaries/aarch64-linux</code>, <code>binaries/x86_64-linux</code>, "
            "<code>binaries/x86_64-windows</code>, <code>binaries/aarch64-darwin</code>; one FMU can carry "
            "binaries for several platforms"
        )
        example = (
            f"unzip {fmu_name} -d {name}\ncd {name}\nmkdir -p binaries/aarch64-linux\n"
            f"{compile_aarch64.format(folder='aarch64-linux')}\nzip -r ../{fmu_name} binaries/aarch64-linux"
        )
        fmpy_build = "the file list is in <code>sources/buildDescription.xml</code>"
    categories = "\n".join(f"<li><code>{e(n)}</code>: {e(d)}</li>" for n, d in LOG_CATEGORIES)
    tunables = ", ".join(f"<code>{e(v.name)}</code>" for v in info.variables if v.tunable)
    states = ", ".join(f"<code>{e(v.name)}</code>" for v in info.states)
    indicators = ", ".join(f"<code>{e(v.name)}</code>" for v in info.event_indicators)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{name} (FMI {fmi_version}.0)</title>
<style>
body {{ font-family: sans-serif; max-width: 70em; margin: 2em auto; line-height: 1.4; }}
table {{ border-collapse: collapse; }}
td, th {{ border: 1px solid #ccc; padding: 0.2em 0.5em; vertical-align: top; text-align: left; }}
code, pre {{ background: #f4f4f4; }}
pre {{ padding: 0.5em; overflow-x: auto; }}
</style>
</head>
<body>
<h1>{name}</h1>
<p>{e(info.description)}. Version {e(info.version)}, FMI {fmi_version}.0, Model Exchange and Co-Simulation in one binary.</p>

<h2>The model</h2>
<p>A two-wheeled self-balancing robot: a body (the pendulum) pitching about the wheel axle, two wheels driven by
motors whose torques act between wheel and body, and a non-tilting chassis at the axle. The robot drives
forward, turns about the vertical axis and may slide sideways: while the lateral ground force stays inside the
static friction cone the wheels stick; once it would leave the cone they slip, with kinetic friction, until
the lateral sliding stops. When the tilt reaches <code>alpha_fall</code> the body lies on the ground and the
robot comes to rest (<code>fallen</code> becomes true).</p>
<p>Continuous states: {states}. The inputs are the two motor torques and disturbance forces and torques; the
outputs are the states, wheel rates relative to the body (as the motor encoders see them), the readings of an
IMU on the body axis at <code>imu_height</code> (gyroscope and specific force, body frame), the ground forces,
the friction use and the total mechanical energy.</p>

<h2>Interfaces</h2>
<ul>
<li><b>Model Exchange</b>: the importer integrates the states. The events are state events only, with the
event indicators {indicators} (stick/slip switching and the fall); at an event the FMU may reset states
(the fall stops the robot, the end of a slide zeroes <code>v_lat</code>).</li>
<li><b>Co-Simulation</b>: each communication step is split into equal fixed-step RK4 substeps no longer than
the parameter <code>rk4_step</code>; events are handled at substep boundaries. The step size may vary.</li>
</ul>
<p>Fixed parameters can be set only before initialization mode is left. The tunable parameters ({tunables})
can also be changed during the simulation (in event mode for Model Exchange, between steps for
Co-Simulation); each change is checked at once, so change <code>mu_static</code> and <code>mu_kinetic</code>
together in one call when their order would otherwise be violated (<code>mu_kinetic</code> may not exceed
<code>mu_static</code>).</p>

<h2>Errors and logging</h2>
<p>A call that fails returns Error and logs why, naming the function and the variable: an unknown value
reference, a wrong type, setting an output or a fixed parameter at the wrong time, a NaN or infinite value,
non-physical parameters (checked when initialization mode is left and whenever a tunable parameter changes), a
call in the wrong state. After an error the instance refuses every call except reset, free and restoring a
saved FMU state. Log categories:</p>
<ul>
{categories}
</ul>

<h2>Variables</h2>
<table>
<tr><th>Name</th><th>Value reference</th><th>Kind</th><th>Type</th><th>Unit</th><th>Start</th><th>Description</th></tr>
{_variable_rows(info)}
</table>

<h2>Compiling the binary for another platform</h2>
<p>The folder <code>sources/</code> holds everything needed: the model (<code>model.c</code>,
<code>model.h</code>, the generated <code>variables.h</code>), the FMI layer (<code>instance.c</code>,
<code>instance.h</code>, <code>{e(sources[-1])}</code>) and the FMI {fmi_version}.0 headers. Any C99 compiler
will do; the library must be linked with the C math library. Put the result into the platform's folder,
named <code>{name}</code> plus the platform's shared-library extension: {folders}.</p>
<p>For example, for a 64-bit ARM Linux board (e.g. a Raspberry Pi), with a cross compiler:</p>
<pre>{example}</pre>
<p>or natively on the board with <code>gcc</code> in place of <code>aarch64-linux-gnu-gcc</code>. With
Microsoft Visual C++: <code>cl /LD /O2 /I sources {msvc_files} /Fe:{name}.dll</code>.
fmpy can do it too (<code>fmpy compile {fmu_name}</code>, which uses CMake; {fmpy_build}).</p>
</body>
</html>
"""
