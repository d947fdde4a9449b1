"""Topic selection of the bag readers: a default topic the bag lacks falls back to the only topic of its type.

Bags with renamed topics are written by the fixture writers (:mod:`tests.support.io_fixtures`); the real Husky
bag (``/fix``, ``/husky_velocity_controller/odom``) runs ``label-path`` end to end with no topic option.
"""

from __future__ import annotations

import warnings

import pytest

from stability_nav.errors import RecordingError
from stability_nav.io.readers import read_recording
from stability_nav.io.validate import RecordingWarning
from stability_nav.topics import DEFAULT_TOPICS, Topics, unread_topic_hint
from tests.support.io_fixtures import HUSKY_BAG, require_shared

JACKAL_ODOM = "/jackal_velocity_controller/odom"


def _rename(**names: str):
    """A ``make_bag`` tweak renaming default topics: ``_rename(gps="/fix")`` moves ``/gps/fix`` to ``/fix``."""

    def tweak(topics, f):
        for stream, new in names.items():
            topics[new] = topics.pop(getattr(DEFAULT_TOPICS, stream))

    return tweak


def _read_with_notes(path, **kw):
    """``read_recording`` and the messages of the RecordingWarnings it gave (the fixture's GPS note dropped)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = read_recording(path, rate_hz=None, **kw)
    notes = [str(w.message) for w in caught if issubclass(w.category, RecordingWarning)]
    return rec, [n for n in notes if "GPS messages without a fix" not in n]


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_the_only_navsatfix_topic_stands_in_for_a_missing_default_with_one_note(make_bag, fmt):
    path = make_bag(fmt, _rename(gps="/fix"))
    rec, notes = _read_with_notes(path)
    assert notes == [
        f"no /gps/fix in {path.name}; reading the only sensor_msgs/msg/NavSatFix topic, /fix (--gps-topic sets it)"
    ]
    assert len(rec.gps.t_ns) == 8 and rec.odom is not None and rec.topics["/fix"] == "sensor_msgs/msg/NavSatFix"


@pytest.mark.parametrize(
    ("stream", "new", "field"),
    [
        ("odom", JACKAL_ODOM, "odom"),
        ("imu", "/microstrain/imu", "imu"),
        ("camera_info", "/cam/info", "camera_info"),
    ],
)
def test_every_stream_falls_back_to_its_only_topic(make_bag, stream, new, field):
    rec, notes = _read_with_notes(make_bag("mcap", _rename(**{stream: new})))
    assert len(notes) == 1 and f"no {getattr(DEFAULT_TOPICS, stream)} in " in notes[0]
    assert f"topic, {new} (--{stream.replace('_', '-')}-topic sets it)" in notes[0]
    assert getattr(rec, field) is not None


def test_the_image_stream_falls_back_to_its_only_image_topic(make_bag):
    def tweak(topics, f):
        topics.pop("/camera/raw")
        topics["/front/compressed"] = topics.pop(DEFAULT_TOPICS.image)

    rec, notes = _read_with_notes(make_bag("mcap", tweak))
    assert notes == [notes[0]] and "sensor_msgs/msg/CompressedImage topic, /front/compressed" in notes[0]
    assert len(rec.images) == 5


@pytest.mark.filterwarnings("ignore:.*dropped 2 of 10 GPS")
def test_several_candidates_are_one_error_line_listing_them_and_the_option(make_bag):
    def tweak(topics, f):
        topics["/fix"] = topics.pop("/gps/fix")
        topics["/navsat/fix"] = topics["/fix"]

    path = make_bag("ros1", tweak)
    with pytest.raises(RecordingError) as info:
        read_recording(path)
    message = str(info.value)
    assert "\n" not in message
    assert "no gps topic '/gps/fix', and the bag has several sensor_msgs/msg/NavSatFix topics" in message
    assert "'/fix', '/navsat/fix'; pick one with --gps-topic TOPIC" in message
    assert "--gps-topic '' to read without it" in message  # gps is optional here
    assert len(read_recording(path, topics=Topics(gps="/navsat/fix")).gps.t_ns) == 8  # what the error says
    assert read_recording(path, topics=Topics(gps="")).gps is None


def test_several_image_topics_for_a_required_stream_offer_no_skip(make_bag):
    path = make_bag("mcap", _rename(image="/front/compressed"))  # and /camera/raw: two candidates
    with pytest.raises(RecordingError, match=r"several .*CompressedImage or .*Image topics: '/camera/raw', '/front/"):
        read_recording(path, require=["images"])
    with pytest.raises(RecordingError) as info:
        read_recording(path, require=["images"])
    assert "read without it" not in str(info.value)


def test_an_explicit_topic_is_never_replaced(make_bag):
    path = make_bag("ros1", _rename(gps="/fix"))
    with pytest.raises(RecordingError) as info:
        read_recording(path, topics=Topics(gps="/gps/other"))
    message = str(info.value)
    assert "gps topic '/gps/other' is not in the bag, which has sensor_msgs/msg/NavSatFix topic(s) '/fix'" in message
    assert "--gps-topic" in message and "\n" not in message
    # the default name, named on purpose (as the CLI's --gps-topic /gps/fix does), is not replaced either
    with pytest.raises(RecordingError, match=r"gps topic '/gps/fix' is not in the bag.* '/fix'"):
        read_recording(path, topics=Topics.named(gps="/gps/fix"))


def test_an_explicit_topic_of_a_type_the_bag_lacks_lists_its_topics(make_bag):
    path = make_bag("mcap", lambda topics, f: topics.pop("/gps/fix"))
    pattern = r"no sensor_msgs/msg/NavSatFix topic \(its topics: '/camera/.*--gps-topic '' skips it"
    with pytest.raises(RecordingError, match=pattern):
        read_recording(path, topics=Topics(gps="/fix"))


def test_a_missing_default_without_candidates_is_left_out_silently(make_bag):
    rec, notes = _read_with_notes(make_bag("mcap", lambda topics, f: topics.pop("/odom")))
    assert rec.odom is None and notes == []


def test_named_topics_compare_and_serialise_as_plain_topics():
    named = Topics.named(gps="/fix")
    assert named == Topics(gps="/fix") and named.explicit == {"gps"} and Topics().explicit == frozenset()
    assert named.to_dict() == {**DEFAULT_TOPICS.to_dict(), "gps": "/fix"}


def test_unread_topic_hint_names_the_option_that_reads_it():
    topics = {JACKAL_ODOM: "nav_msgs/msg/Odometry", "/imu/data": "sensor_msgs/msg/Imu"}
    assert unread_topic_hint(topics, "odom") == (
        f"its nav_msgs/msg/Odometry topic '{JACKAL_ODOM}' was not read (--odom-topic {JACKAL_ODOM} reads it)"
    )
    assert unread_topic_hint(topics, "gps") == ""
    two = {"/a": "nav_msgs/msg/Odometry", "/b": "nav_msgs/msg/Odometry"}
    assert "topics '/a', '/b' were not read (--odom-topic picks one)" in unread_topic_hint(two, "odom")


def test_husky_label_path_with_no_topic_option_runs_end_to_end(tmp_path, capsys, monkeypatch):
    """The user's command on the real Husky bag: ``/fix`` and the Husky odometry are picked, with one note each."""
    from stability_nav.app.cli import main

    bag = require_shared(HUSKY_BAG)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    out = tmp_path / "husky"
    assert main(["label-path", str(bag), "--imu-to-body", "-z,-x,y", "--resample", "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert (
        "note: no /gps/fix in husky_outdoor_gps.bag; reading the only sensor_msgs/msg/NavSatFix topic, /fix "
        "(--gps-topic sets it)" in stdout
    )
    assert stdout.count("note: no /odom in husky_outdoor_gps.bag;") == 1
    assert "pose gps" in stdout
    rows = (out / "labels.csv").read_text().splitlines()
    assert rows[0].startswith("recording,t,") and len(rows) > 700
