"""`plant-sim list`: the bundled trucks and scenarios."""

from __future__ import annotations

import argparse

from plant_sim.params import bundled_trucks
from plant_sim.scenario import bundled_scenarios, load_scenario


def add_subparser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser("list", help="list the bundled trucks and scenarios")
    p.set_defaults(func=_list)


def _list(args: argparse.Namespace) -> int:
    print("trucks:")
    for name in bundled_trucks():
        print(f"  {name}")
    print("scenarios:")
    for name in bundled_scenarios():
        print(f"  {name:<20} {load_scenario(name).description}")
    return 0
