"""The robot has no torch: importing every module of runtime/ and firmware_bridge/ (and the CLI
commands the robot runs) must never import it."""
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

PROBE = r"""
import importlib, json, pkgutil, sys
names = []
for pkg_name in ("runtime", "firmware_bridge"):
    pkg = importlib.import_module(pkg_name)
    names.append(pkg_name)
    for info in pkgutil.walk_packages(pkg.__path__, prefix=pkg_name + "."):
        names.append(info.name)
names += ["tracenet.cli", "tracenet.commands.run", "tracenet.commands.install_service", "tracenet.commands.bench"]
failed = {}
for n in names:
    try:
        importlib.import_module(n)
    except Exception as e:  # reported below: a module that cannot even be imported is a failure too
        failed[n] = f"{type(e).__name__}: {e}"
print(json.dumps({"imported": names, "failed": failed, "torch": sorted(m for m in sys.modules
                  if m == "torch" or m.startswith("torch."))}))
"""


def test_runtime_and_firmware_bridge_never_import_torch():
    r = subprocess.run([sys.executable, "-c", PROBE], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert result["failed"] == {}
    assert len(result["imported"]) > 15  # the walk really found the modules
    assert "runtime.daemon" in result["imported"] and "firmware_bridge.receiver" in result["imported"]
    assert result["torch"] == [], f"torch was imported: {result['torch'][:5]}"


def test_the_probe_would_see_torch():
    # the check above can fail: the same probe after importing torch reports it
    r = subprocess.run([sys.executable, "-c", "import torch\n" + PROBE], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "torch" in json.loads(r.stdout.strip().splitlines()[-1])["torch"]


def test_scoring_an_onnx_file_loads_no_torch(tmp_path):
    """`tracenet evaluate MODEL.onnx` (and the benches that score exported files) run where torch
    is not installed: the ONNX path of train.evaluate imports none of the torch modules."""
    from tests.model_factory import save_model, write_painted_drive

    model = save_model(tmp_path / "m.onnx")
    drive = write_painted_drive(tmp_path / "d", [{"straight": (314, 150)}, {"left": (100, 200)}])
    probe = ("import sys, json\nfrom train.evaluate import evaluate\n"
             f"evaluate({str(model)!r}, [{str(drive)!r}], {str(tmp_path / 'ev')!r}, progress=False)\n"
             "print(json.dumps(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.'))))")
    r = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == []
    assert (tmp_path / "ev" / "evaluation.json").exists()
