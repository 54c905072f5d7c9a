"""``params/defaults.yaml``: every node's parameters with their defaults and descriptions, from the node specs.

The file is for ``ros2 run ... --ros-args --params-file`` users who start the nodes without the launcher (copy
it, change what you need); a test keeps it equal to the specs. Regenerate after changing a spec::

    python -m implant_bringup.params              # the checkout's implant_bringup/params/defaults.yaml
    python -m implant_bringup.params --out FILE   # anywhere else ('-': print it)
"""

from __future__ import annotations

import argparse
from pathlib import Path

from implant_bringup.schema import node_specs, params_yaml

PATH = Path(__file__).resolve().parent.parent / "params" / "defaults.yaml"


def defaults_yaml() -> str:
    return params_yaml({role: {} for role in node_specs()}, [
        "Every node's parameters and defaults (generated from the node specs: python -m implant_bringup.params)",
        "Use with: implant_sim_node --ros-args --params-file defaults.yaml (each node reads its own section)."])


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
