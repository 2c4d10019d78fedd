"""make test runs its test files in listed groups (Makefile LANE_A / LANE_B): every test file is in one."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def lane_paths() -> list[str]:
    """The paths named in the Makefile's LANE_A and LANE_B (continued lines joined)."""
    text = (ROOT / "Makefile").read_text().replace("\\\n", " ")
    lanes = re.findall(r"^LANE_[AB]\s*=\s*(.+)$", text, flags=re.M)
    assert len(lanes) == 2, "Makefile must define LANE_A and LANE_B"
    return [p for lane in lanes for group in re.findall(r'"([^"]*)"', lane) for p in group.split()]


def test_every_test_file_runs_in_exactly_one_lane():
    named = lane_paths()
    assert all((ROOT / p).exists() for p in named), [p for p in named if not (ROOT / p).exists()]
    for f in sorted((ROOT / "tests").rglob("test_*.py")):
        rel = f.relative_to(ROOT)
        covering = [p for p in named if rel == Path(p) or Path(p) in rel.parents]
        assert len(covering) == 1, f"{rel} is run by {covering or 'no lane'} (Makefile LANE_A / LANE_B)"
