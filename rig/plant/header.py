"""Generate the C header `variables.h` (value references, state table) from the variable table."""

from __future__ import annotations

from rig.plant.variables import ModelInfo

_KIND = {
    ("parameter", False): "KIND_PARAMETER_FIXED",
    ("parameter", True): "KIND_PARAMETER_TUNABLE",
    ("input", False): "KIND_INPUT",
    ("output", False): "KIND_OUTPUT",
    ("local", False): "KIND_LOCAL",
}


def variables_header(info: ModelInfo) -> str:
    vs = info.variables
    lines = [
        "/* Generated from fmu/variables.toml by rig/fmu_header.py: do not edit. */",
        "#ifndef VARIABLES_H",
        "#define VARIABLES_H",
        "",
        "#include <stdbool.h>",
        "",
        f'#define MODEL_NAME "{info.name}"',
        f'#define MODEL_GUID "{info.guid}"',
        "",
        "typedef enum {",
        *[f"    VR_{v.c_name} = {v.vr}," for v in vs],
        "} ValueReference;",
        "",
        f"#define N_VARIABLES {len(vs) + 1} /* value references 1..{len(vs)}; 0 is unused */",
        f"#define N_STATES {len(info.states)}",
        f"#define N_EVENT_INDICATORS {len(info.event_indicators)}",
        "",
        "typedef enum { KIND_PARAMETER_FIXED, KIND_PARAMETER_TUNABLE, KIND_INPUT, KIND_OUTPUT, KIND_LOCAL } VariableKind;",
        "",
        "typedef struct {",
        "    const char *name;",
        "    VariableKind kind;",
        "    bool is_boolean;",
        "    double start; /* parameters and inputs */",
        "} VariableInfo;",
        "",
        "static const VariableInfo VARIABLES[N_VARIABLES] = {",
        '    [0] = {"", KIND_LOCAL, false, 0.0},',
    ]
    for v in vs:
        start = float(v.start) if v.start is not None else 0.0
        boolean = "true" if v.type == "boolean" else "false"
        lines.append(f'    [VR_{v.c_name}] = {{"{v.name}", {_KIND[(v.kind, v.tunable)]}, {boolean}, {start!r}}},')
    lines += [
        "};",
        "",
        "static const ValueReference STATE_VR[N_STATES] = {" + ", ".join(f"VR_{s.c_name}" for s in info.states) + "};",
        "static const ValueReference DERIVATIVE_VR[N_STATES] = {"
        + ", ".join(f"VR_{d.c_name}" for d in info.derivatives)
        + "};",
        "static const ValueReference EVENT_INDICATOR_VR[N_EVENT_INDICATORS] = {"
        + ", ".join(f"VR_{z.c_name}" for z in info.event_indicators)
        + "};",
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)
