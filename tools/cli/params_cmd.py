"""``mwomr params``: the parameter table (name, unit, default, bounds, description), or a config as TOML."""

from __future__ import annotations

import argparse
import json

from ..runs.config import load_full_config, resolved_config_toml
from .args import add_command, add_config_args


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "params", "list every parameter with unit, default, bounds and description",
        """Every parameter of the firmware, the simulator and each HAL backend, declared once in the schema files
        (firmware/params.toml, host_sim/params.toml, hal/params_*.toml): its value (the default, or --config's),
        unit, rule and description. --toml prints the effective configuration as a TOML file that --config reads
        back; --json the declarations.""")
    add_config_args(p)
    what = p.add_mutually_exclusive_group()  # one output format: `--toml --json` once printed TOML only, silently
    what.add_argument("--toml", action="store_true", help="print the effective configuration as TOML")
    what.add_argument("--json", action="store_true", help="print the declarations as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_full_config(args.config)
    if args.toml:
        print(resolved_config_toml(cfg), end="")  # the writer of each run folder's config.toml
        return 0
    rows = [
        {"name": p.name, "unit": p.unit, "value": getattr(getattr(cfg, p.section), p.key), "default": p.default,
         "rule": p.rule_text(), "description": p.description}
        for p in cfg.params
    ]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    w = max(len(r["name"]) for r in rows)
    for r in rows:
        unit = f"[{r['unit']}]" if r["unit"] else ""
        print(f"{r['name']:<{w}}  {r['value']!s:>10} {unit:<22} {r['rule']:<28} {r['description']}")
    return 0
