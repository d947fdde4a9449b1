"""trial.json: one typed record, written with a schema version and read back by every reader."""

from __future__ import annotations

import json

import pytest

from stability_nav.errors import RecordingError
from stability_nav.io.trial_meta import (
    TRIAL_META_SCHEMA,
    MarkerPlacement,
    Schedule,
    TrialMeta,
    read_trial_meta,
    write_trial_meta,
)

META = TrialMeta(
    trial_id="dirt_1.0_r000",
    terrain={"name": "dirt"},
    speed_mps=1.0,
    marker=MarkerPlacement(position_m=(12.0, 0.0, 0.7)),
    schedule=Schedule(idle_s=1.0, drive_start_s=1.0, drive_end_s=9.5, stop_distance_m=2.5),
)


def test_round_trip_keeps_the_typed_record_and_the_json_layout(tmp_path):
    path = write_trial_meta(tmp_path, META)
    raw = json.loads(path.read_text())
    assert raw["schema_version"] == TRIAL_META_SCHEMA and raw["marker"]["id"] == 23 and "robot" not in raw
    back = read_trial_meta(tmp_path)
    assert back.marker == META.marker and back.schedule == META.schedule and back.terrain_name == "dirt"
    assert back == raw and back["marker"]["position_m"] == [12.0, 0.0, 0.7]  # also a mapping of the layout
    assert back.get("geodetic_origin") is None and back.get("marker", {})["dictionary"] == "DICT_6X6_250"


def test_missing_file_is_empty_and_old_or_partial_files_still_read(tmp_path):
    assert read_trial_meta(tmp_path) == {} and not read_trial_meta(tmp_path)
    (tmp_path / "trial.json").write_text(json.dumps({"trial_id": "x", "speed_mps": 0.5, "operator": "jo"}))
    meta = read_trial_meta(tmp_path)  # no schema_version: same layout as schema 1
    assert meta.speed_mps == 0.5 and meta.schema_version == 1 and meta["operator"] == "jo"


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ({"schema_version": 99}, "has schema 99, expected 1; re-simulate"),
        ({"marker": {"position_m": [1, 0, 0], "colour": "red"}}, r"'marker'.*unknown keys \['colour'\]"),
        ({"schedule": [1, 2]}, "'schedule'.*must be a JSON object"),
    ],
)
def test_bad_files_give_one_clear_error(tmp_path, content, match):
    (tmp_path / "trial.json").write_text(json.dumps(content))
    with pytest.raises(RecordingError, match=match):
        read_trial_meta(tmp_path)
