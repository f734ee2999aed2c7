"""`wiprig scenario`: a scenario resolved (every value explicit, overrides and faults applied), or the list.

This is how a controller in its own process (`python -m controllers`) learns
the scenario without importing the rig: it reads what this command prints.
"""

from __future__ import annotations

import argparse
import json

from rig.cli.options import add_scenario_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    s = subparsers.add_parser(
        "scenario", help="print a scenario resolved (TOML, or --json), or --list the shipped ones"
    )
    add_scenario_arguments(s)
    s.add_argument("--json", action="store_true", help="JSON instead of TOML")
    s.add_argument("--list", action="store_true", help="the names of the shipped scenarios")
    s.set_defaults(func=_scenario)


def _scenario(args: argparse.Namespace) -> int:
    from rig.scenario import (
        list_scenarios,
        load_scenario,
        scenario_to_toml,
        with_faults,
    )

    if args.list:
        print("\n".join(list_scenarios()))
        return 0
    scenario = with_faults(load_scenario(args.scenario, args.set), args.fault)
    print(json.dumps(scenario.model_dump(mode="json")) if args.json else scenario_to_toml(scenario), end="")
    return 0
