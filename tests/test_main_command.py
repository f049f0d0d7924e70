"""The README's main command, exactly as a user types it, on a fresh working directory."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

from rodrun.log import read_run

ROOT = Path(__file__).resolve().parents[1]


def test_readme_main_command(tmp_path):
    readme = (ROOT / "README.md").read_text()
    assert "rodrun sim configs/circle.yaml" in readme
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    exe = shutil.which("rodrun") or str(Path(sys.executable).with_name("rodrun"))
    proc = subprocess.run([exe, "sim", "configs/circle.yaml"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    (run_dir,) = (tmp_path / "runs" / "circle").iterdir()
    assert str(run_dir.relative_to(tmp_path)) in proc.stdout  # the path is printed
    assert {p.name for p in run_dir.iterdir()} >= {"run.mcap", "spec.resolved.yaml", "metrics.json"}
    metrics = json.loads((run_dir / "metrics.json").read_text())
    # the paper's result (issue 4 bounds): RMS <= 0.5 mm, max <= 1 mm over [0.3, 2] s
    assert metrics["status"] == "completed"
    assert metrics["tip_error_rms"] <= 0.5e-3 and metrics["tip_error_max"] <= 1e-3
    run = read_run(run_dir / "run.mcap")
    assert run.end.status == "completed" and len(run.channels["/plant"]["t"]) == 20000
