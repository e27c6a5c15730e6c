"""Without the ``train`` extra: the export modules import, and the commands say what to install.

torch is made unimportable in a fresh interpreter (``sys.modules["torch"] = None``
makes every ``import torch`` raise ``ModuleNotFoundError``), as on a machine
where only the base package is installed.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

NO_TORCH = "import sys; sys.modules['torch'] = None\n"


def _run(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", NO_TORCH + code], capture_output=True,
                          text=True, check=False, timeout=120)


def test_export_modules_import_without_torch() -> None:
    proc = _run("import pluto.export.train, pluto.export.runs, pluto.export.fitting, "
                "pluto.export.onnx_export, pluto.export.pipeline, pluto.demo\n"
                "assert 'torch' not in [m for m, v in sys.modules.items() if v is not None]")
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("argv", [
    ["train", "--data", "SET", "--out", "OUT"],
    ["train", "--model", "pluto", "--data", "SET", "--out", "OUT", "--tcn-run", "SET"],
    ["export", "SET", "--out", "OUT"],
    ["demo", "--quick", "--out", "OUT"],
])
def test_commands_needing_torch_say_which_extra_to_install(
        small_set: Path, tmp_path: Path, argv: list[str]) -> None:
    out = tmp_path / "out"
    args = [{"SET": str(small_set), "OUT": str(out)}.get(a, a) for a in argv]
    proc = _run(f"from pluto.cli import main; sys.exit(main({args!r}))")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "needs torch, which is not installed; install the 'train' extra" in proc.stderr
    assert "pip install -e '.[train]'" in proc.stderr
    assert not out.exists()
