"""--preset auto: the preset a time budget gets from a measured table, and why."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rawnerf.nerf.training.auto import choose_preset, load_preset_table, psnr_at, speed_ratio, table_from_json
from rawnerf.nerf.training.presets import PRESETS
from rawnerf.rawio import RawnerfError


def _table() -> dict:
    """fast learns quickest and plateaus; balanced overtakes it at 2 min; quality only pays after 5 min."""
    return {
        "format": "rawnerf-preset-table",
        "version": 1,
        "metric": "raw_psnr",
        "scene": "dark-room",
        "presets": {
            "fast": {"rays_per_s": 20000.0, "points": [{"seconds": 30, "raw_psnr": 34.0}, {"seconds": 120, "raw_psnr": 36.0}, {"seconds": 600, "raw_psnr": 37.0}]},
            "balanced": {"rays_per_s": 10000.0, "points": [{"seconds": 60, "raw_psnr": 33.0}, {"seconds": 120, "raw_psnr": 36.0}, {"seconds": 300, "raw_psnr": 38.1}, {"seconds": 600, "raw_psnr": 38.5}]},
            "quality": {"rays_per_s": 4000.0, "points": [{"seconds": 120, "raw_psnr": 30.0}, {"seconds": 600, "raw_psnr": 39.0}]},
        },
    }  # fmt: skip


def test_interpolates_in_log_time_and_holds_the_last_value() -> None:
    fast = table_from_json(_table()).curves[0]
    assert psnr_at(fast, 29.0) is None
    assert psnr_at(fast, 30.0) == pytest.approx(34.0)
    assert psnr_at(fast, 60.0) == pytest.approx(35.0)  # halfway in log time between 30 s and 120 s
    assert psnr_at(fast, 3600.0) == pytest.approx(37.0)


def test_picks_the_best_measured_preset_and_cites_the_numbers() -> None:
    name, why = choose_preset(5, _table())
    assert name == "balanced"
    assert why.startswith("balanced reaches 38.1 dB raw PSNR in 5 min on the reference machine vs fast 36.6 dB, quality 35.1 dB")
    assert choose_preset(1, _table())[0] == "fast"  # 35.0 dB vs balanced's 33.0; quality not yet measured
    assert "quality not measured that early (first after 2 min)" in choose_preset(1, _table())[1]
    assert choose_preset(10, _table())[0] == "quality"  # 39.0 vs 38.5 vs 37.0


def test_a_tie_goes_to_the_faster_preset() -> None:
    # At 2 min fast and balanced both reach 36.0 dB.
    name, why = choose_preset(2, _table())
    assert name == "fast" and "balanced 36.0 dB" in why


def test_budgets_outside_the_measurements() -> None:
    name, why = choose_preset(0.25, _table())  # 15 s: before every first point
    assert name == "fast"
    assert "shorter than any measured run" in why and "34.0 dB raw PSNR after 30 s" in why
    name, why = choose_preset(120, _table())  # 2 h: past every last point
    assert name == "quality" and "39.0 dB" in why and "beyond the longest measured run (10 min)" in why


def test_speed_ratio_shifts_the_time_axis() -> None:
    table = table_from_json(_table())
    # A machine twice as fast does here in 2.5 min what the reference machine does in 5.
    speed = speed_ratio(table, "fast", 40000.0)
    assert speed == pytest.approx(2.0)
    name, why = choose_preset(2.5, table, speed=speed)
    assert name == "balanced" and "in 2.5 min here (5 min on the reference machine, 2x its speed)" in why


def test_only_allowed_presets_are_chosen() -> None:
    assert choose_preset(10, _table(), names=("fast", "balanced"))[0] == "balanced"
    with pytest.raises(RawnerfError, match="none of the presets ultra"):
        choose_preset(10, _table(), names=("ultra",))


@pytest.mark.parametrize("minutes", [0, -1, float("nan"), float("inf")])
def test_bad_budgets_are_refused(minutes: float) -> None:
    with pytest.raises(RawnerfError, match="positive number of minutes"):
        choose_preset(minutes, _table())


def test_bad_tables_are_refused_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "table.json"
    path.write_text("{not json")
    with pytest.raises(RawnerfError, match="invalid JSON") as info:
        load_preset_table(path)
    assert info.value.path == str(path)
    broken = _table()
    del broken["presets"]["fast"]["points"][0]["raw_psnr"]
    path.write_text(json.dumps(broken))
    with pytest.raises(RawnerfError, match="preset 'fast' lacks rays_per_s or points"):
        load_preset_table(path)
    path.write_text(json.dumps({**_table(), "version": 9}))
    with pytest.raises(RawnerfError, match="format/version"):
        load_preset_table(path)


def test_the_shipped_table_covers_the_presets() -> None:
    table = load_preset_table()
    assert {c.name for c in table.curves} >= set(PRESETS)
    assert table.metric == "raw_psnr"
    for minutes in (0.1, 1.0, 30.0):
        name, why = choose_preset(minutes, table, names=tuple(PRESETS))
        assert name in PRESETS and why.startswith(name)
