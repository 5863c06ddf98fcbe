import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


@pytest.fixture
def scenario_file(tmp_path):
    """Write a variant of a shipped scenario: scenario_file('line.toml', rounds=1)."""
    def make(name: str, **chaos) -> Path:
        text = (REPO / "scenarios" / name).read_text()
        for key, value in chaos.items():
            lines = [ln for ln in text.splitlines() if not ln.startswith(f"{key} =")]
            i = lines.index("[chaos]")
            lines.insert(i + 1, f"{key} = {value}")
            text = "\n".join(lines) + "\n"
        p = tmp_path / f"{Path(name).stem}-variant.toml"
        p.write_text(text)
        return p
    return make
