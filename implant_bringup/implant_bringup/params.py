"""``params/defaults.yaml``: every node's parameters with their defaults and descriptions, from the node specs.

The file is for ``ros2 run ... --ros-args --params-file`` users who start the nodes without the launcher (copy
it, change what you need); a test keeps it equal to the specs. Regenerate after changing a spec::

    python -m implant_bringup.params              # the checkout's implant_bringup/params/defaults.yaml
    python -m implant_bringup.params --out FILE   # anywhere else ('-': print it)
"""

from __future__ import annotations

import argparse
from pathlib import Path

from implant_bringup.stack import NODE_NAMES, node_specs

PATH = Path(__file__).resolve().parent.parent / "params" / "defaults.yaml"


def defaults_yaml() -> str:
    lines = ["# Every node's parameters and defaults (generated from the node specs: python -m implant_bringup.params)",
             "# Use with: implant_sim_node --ros-args --params-file defaults.yaml (each node reads its own section)."]
    for role, specs in node_specs().items():
        lines.append(f"{NODE_NAMES[role]}:")
        lines.append("  ros__parameters:")
        for spec in specs:
            value = spec.default
            text = ("true" if value else "false") if isinstance(value, bool) else \
                f'"{value}"' if isinstance(value, str) else \
                "[" + ", ".join(f'"{v}"' for v in value) + "]" if isinstance(value, list) else repr(value)
            bounds = []
            if spec.choices:
                bounds.append("one of " + ", ".join(c or "''" for c in spec.choices))
            if spec.low is not None:
                bounds.append(f">= {spec.low:g}" + (f", <= {spec.high:g}" if spec.high is not None else ""))
            note = f" ({'; '.join(bounds)})" if bounds else ""
            lines.append(f"    {spec.name}: {text}  # {spec.description}{note}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m implant_bringup.params", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(PATH), help="the file to write, '-' for standard output "
                        "(default: %(default)s)")
    args = parser.parse_args(argv)
    if args.out == "-":
        print(defaults_yaml(), end="")
        return
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(defaults_yaml())
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
