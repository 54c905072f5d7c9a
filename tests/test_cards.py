"""`implant-train cards`: the table of a folder's bundles is their cards' own figures, and a broken manifest is
named rather than skipped."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from implant_core.bundle import ModelBundle
from implant_training.cards import cards_table

IMPLANT_TRAIN = str(Path(sys.executable).parent / "implant-train")


def _bundle(folder: Path, kind: str, **card) -> None:
    bundle = ModelBundle.random("Hopper", kind=kind)
    bundle.card = card
    bundle.save(folder)


def test_cards_table_has_a_row_per_bundle_from_its_card(tmp_path):
    _bundle(tmp_path / "expert", "expert", seed=0, steps=410_000, training_wall_time_s=20_520.4, commit="0123456789ab",
            evaluation={"return_mean": 3501.26, "return_std": 12.4, "episodes": 10, "seeds": "100..109"})
    _bundle(tmp_path / "seed1" / "gail", "gail", seed=1, steps=1_000_448, training_wall_time_s=1387,
            evaluation={"return_mean": 3157.0, "return_std": 7.0})
    _bundle(tmp_path / "bc", "bc")  # a card without figures: empty cells, not an error
    lines = cards_table(tmp_path).splitlines()
    assert lines[0].startswith("| bundle | kind |") and len(lines) == 2 + 3
    assert lines[2] == "| `bc` | bc | plain |  |  |  |  |  |"
    assert lines[3] == ("| `expert` | expert | plain | 0 | 410,000 | 5.7 h | 3501 ± 12 (10 episodes, seeds 100..109) "
                        "| 0123456 |")
    assert lines[4] == "| `seed1/gail` | gail | plain | 1 | 1,000,448 | 23 min | 3157 ± 7 |  |"


def test_cards_command_writes_the_table_and_names_what_it_cannot_read(tmp_path):
    _bundle(tmp_path / "models" / "gail", "gail", seed=0, steps=500_000)
    out = tmp_path / "models" / "cards.md"
    done = subprocess.run([IMPLANT_TRAIN, "cards", str(tmp_path / "models"), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "| `gail` | gail | plain | 0 | 500,000 |" in out.read_text() and "cards.md: 1 bundle\n" in done.stdout

    (tmp_path / "models" / "broken").mkdir()
    (tmp_path / "models" / "broken" / "bundle.json").write_text('{"kind": "gail", ')
    broken = subprocess.run([IMPLANT_TRAIN, "cards", str(tmp_path / "models")], capture_output=True, text=True,
                            timeout=120)
    assert broken.returncode == 2 and "broken/bundle.json: not a readable bundle manifest" in broken.stderr
    empty = subprocess.run([IMPLANT_TRAIN, "cards", str(tmp_path / "nothing")], capture_output=True, text=True,
                           timeout=120)
    assert empty.returncode == 2 and "no folder" in empty.stderr
