"""An index of the model bundles under a folder, one row per bundle read from its card: what it is, its training
seed, steps and wall time, its evaluation and the commit that made it.

This is the table a models README or a report starts from (``implant-train cards models/hopper``), so that the
figures in it are the cards' own rather than copied by hand. Only the manifests (``bundle.json``) are read, never
the weights.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from implant_core.bundle import MANIFEST, ModelBundle, code_commit, write_manifest

COLUMNS = ("bundle", "kind", "observation", "seed", "steps", "train wall time", "evaluation return", "commit")


def bundle_manifests(root: str | Path) -> list[tuple[Path, dict[str, Any]]]:
    """Every bundle under ``root`` (``root`` itself included), by path, with its manifest.

    :raises ValueError: naming the file, for a manifest that is not a JSON object with a ``kind``.
    """
    root = Path(root)
    found = []
    for path in sorted(root.rglob(MANIFEST)):
        try:
            manifest = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path}: not a readable bundle manifest ({error})") from None
        if not isinstance(manifest, dict) or "kind" not in manifest:
            raise ValueError(f"{path}: not a bundle manifest (no 'kind')")
        found.append((path.parent, manifest))
    return found


def _wall_time(seconds: Any) -> str:
    if not isinstance(seconds, int | float):
        return ""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _evaluation(evaluation: Any) -> str:
    if not isinstance(evaluation, dict) or "return_mean" not in evaluation:
        return ""
    text = f"{evaluation['return_mean']:.0f}"
    if "return_std" in evaluation:
        text += f" ± {evaluation['return_std']:.0f}"
    where = [f"{evaluation['episodes']} episodes" if "episodes" in evaluation else "",
             f"seeds {evaluation['seeds']}" if "seeds" in evaluation else ""]
    where = ", ".join(w for w in where if w)
    return f"{text} ({where})" if where else text


def bundle_row(folder: Path, manifest: dict[str, Any], root: Path) -> dict[str, str]:
    """One bundle's row of :data:`COLUMNS`; what its card lacks stays empty."""
    card = manifest.get("card") if isinstance(manifest.get("card"), dict) else {}
    relative = folder.relative_to(root).as_posix()
    return {
        "bundle": f"`{relative if relative != '.' else folder.name}`",
        "kind": str(manifest["kind"]),
        "observation": str(manifest.get("observation_variant", "")),
        "seed": str(card.get("seed", "")),
        "steps": f"{card['steps']:,}" if isinstance(card.get("steps"), int) else str(card.get("steps", "")),
        "train wall time": _wall_time(card.get("training_wall_time_s")),
        "evaluation return": _evaluation(card.get("evaluation")),
        "commit": str(card.get("commit", ""))[:7],
    }


def cards_table(root: str | Path) -> str:
    """The Markdown table of every bundle under ``root``.

    :raises ValueError: when there is none, or a manifest cannot be read (naming it).
    """
    root = Path(root)
    bundles = bundle_manifests(root)
    if not bundles:
        raise ValueError(f"no model bundle ({MANIFEST}) under {root}")
    rows = [bundle_row(folder, manifest, root) for folder, manifest in bundles]
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(row[column] for column in COLUMNS) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def reevaluate_cards(root: str | Path, command: str, max_steps: int | None = None,
                     progress: bool = True) -> list[tuple[Path, float, float]]:
    """Run the evaluation of every card under ``root`` made before evaluations clipped the action to the actuators'
    range (no ``action`` in it) again, on its own episodes and seeds, and write it into the card: the bundle's
    weights are untouched, the card keeps the old mean as ``return_mean_unclipped`` and says what re-ran it.
    Experts are left as they are (their squashed actions are in the range already). Returns (bundle folder, old
    mean, new mean) for each card rewritten; ``max_steps`` shortens the episodes (tests).
    """
    from implant_training.export import evaluate_bundle

    todo = [(folder, manifest) for folder, manifest in bundle_manifests(root) if manifest["kind"] != "expert"
            and isinstance((manifest.get("card") or {}).get("evaluation"), dict)
            and "action" not in manifest["card"]["evaluation"]]
    changed = []
    for folder, manifest in tqdm(todo, desc="cards", unit="bundle", disable=not progress):
        before = manifest["card"]["evaluation"]
        first_seed = int(str(before.get("seeds", "100")).split("..")[0])
        after = evaluate_bundle(ModelBundle.load(folder), int(before.get("episodes", 10)), first_seed,
                                max_steps=max_steps)
        after["return_mean_unclipped"] = before.get("return_mean")
        after["rerun"] = {"command": command, "commit": code_commit(),
                          "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        manifest["card"]["evaluation"] = after
        write_manifest(folder, manifest)
        changed.append((folder, before.get("return_mean"), after["return_mean"]))
    return changed
