"""The one-command recipes (experiments/*/bundled.py) and their step runner (experiments/recipe.py)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import recipe  # noqa: E402


def test_tab_recipe_ends_with_the_realistic_stage_and_exports_it(tmp_path):
    out = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "tab" / "bundled.py"), "--workdir", str(tmp_path), "--dry-run"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    lines = [line for line in out.splitlines() if line.startswith("[")]
    assert lines[-1].startswith("[todo] export: copy W/runs/stage16/tab_weights.msgpack")
    for step in ("synth_real200", "synth_real201", "synth_real_touch", "stage14", "stage15", "stage16"):
        assert any(line.startswith(f"[todo] {step}:") for line in lines), step
    assert not any(tmp_path.iterdir())  # a dry run makes nothing


def test_steps_marked_here_ignore_another_checkouts_code(tmp_path):
    """Under `--code DIR` every step runs with DIR first on PYTHONPATH, but a `here` step with this one's."""
    other = tmp_path / "other"
    (other / "fishjax").mkdir(parents=True)
    (other / "fishjax" / "__init__.py").write_text("")
    env = recipe.code_env(other)

    def step(name, here):
        out = tmp_path / f"{name}.txt"
        code = f"import os, pathlib; pathlib.Path({str(out)!r}).write_text(os.environ.get('PYTHONPATH', ''))"
        return recipe.Step(name, out, cmd=[sys.executable, "-c", code], here=here)

    assert recipe.run([step("old", False), step("new", True)], dry_run=False, env=env) == 0
    assert str(other) in (tmp_path / "old.txt").read_text().split(":")
    assert str(other) not in (tmp_path / "new.txt").read_text().split(":")
