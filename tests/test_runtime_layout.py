"""runtime/layout.py: metadata that is not what the contract says is a ModelMetadataError (one line), never a
bare TypeError / ValueError at start nor a value that silently turns every detection off."""
import json

import pytest

from runtime.inference import ModelError, ModelSession
from runtime.layout import ModelMetadataError, parse_layout
from tests.model_factory import save_model, tiny_layout

BASE = tiny_layout().to_metadata()
INPUT = json.loads(BASE["tracenet.input"])
ATT = json.loads(BASE["tracenet.head.attention"])
DIST = json.loads(BASE["tracenet.head.distance"])


@pytest.mark.parametrize("key, value", [
    ("tracenet.threshold", "null"),            # was a bare TypeError
    ("tracenet.threshold", '"high"'),          # was a bare ValueError
    ("tracenet.threshold", "NaN"),             # was accepted: p >= NaN is never true, nothing ever exists
    ("tracenet.threshold", "5"),               # was accepted: nothing ever exists
    ("tracenet.threshold", "0"),               # was accepted: sigmoid >= 0 always, every direction drivable
    ("tracenet.max_distance_m", "null"),       # was a bare TypeError
    ("tracenet.max_distance_m", "-1"),         # was accepted: every distance clipped to -1 m
    ("tracenet.input", json.dumps({**INPUT, "mean": [0.4, 0.4]})),     # was a ValueError in ModelSession
    ("tracenet.input", json.dumps({**INPUT, "std": [0.0, 0.2, 0.2]})),  # was accepted: inf input
    ("tracenet.input", json.dumps({**INPUT, "height": 0})),
    ("tracenet.head.attention", json.dumps({**ATT, "stride": 0})),
    ("tracenet.head.attention", json.dumps({**ATT, "offset": float("nan")})),  # was accepted: u, v NaN
    ("tracenet.head.distance", json.dumps({**DIST, "window": [0, 224]})),
    ("tracenet.provenance", "[1, 2]"),
    # was accepted: the left channel decoded, filtered and driven as a second "straight"
    ("tracenet.classes", '["straight", "straight", "right"]'),
    # was accepted: every frame then failed at the CAN packer (a stop each frame), not at start
    ("tracenet.classes", '["straight", "left", "rigth"]'),
    # were truncated by int(): 16.5-px cells decoded on a 16-px grid, a 314.7-row input fed 314 rows
    ("tracenet.head.attention", json.dumps({**ATT, "stride": 16.5})),
    ("tracenet.head.distance", json.dumps({**DIST, "window": [224.5, 224]})),
    ("tracenet.input", json.dumps({**INPUT, "height": 256.7})),
    ("tracenet.input", json.dumps({**INPUT, "width": True})),
])
def test_bad_values_are_metadata_errors(key, value):
    with pytest.raises(ModelMetadataError, match=key.replace(".", r"\.")):
        parse_layout({**BASE, key: value})


def test_the_good_metadata_still_parses():
    lay = parse_layout(BASE)
    assert lay.threshold == 0.9 and lay.max_distance_m == 15.0 and lay.input.std == tuple(INPUT["std"])
    assert parse_layout({**BASE, "tracenet.threshold": '"0.5"'}).threshold == 0.5   # as before


@pytest.mark.parametrize("meta", [{"tracenet.threshold": "null"},
                                  {"tracenet.input": json.dumps({**INPUT, "mean": [0.4, 0.4]})}])
def test_the_session_names_the_file_in_one_line(tmp_path, meta):
    path = save_model(tmp_path / "m.onnx", metadata=meta)
    with pytest.raises(ModelError) as e:
        ModelSession(path, warmup_runs=0)
    assert str(path) in str(e.value) and "\n" not in str(e.value)
