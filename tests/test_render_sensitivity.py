"""experiments.render_sensitivity on real MuJoCo renders: the image change grows with the pole's tilt."""

from __future__ import annotations

import json

from experiments import render_sensitivity


def test_pixel_change_grows_with_the_tilt_for_both_qualities():
    for quality in ("fast", "standard"):
        change = render_sensitivity.pixel_change(quality, (0.25, 1.0, 5.0), size=48)
        assert 0 < change[0.25] < change[1.0] < change[5.0], (quality, change)


def test_main_prints_the_table_and_a_json_line(capsys):
    render_sensitivity.main(["--size", "32"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("| tilt (deg) |") and lines[-2].startswith("| standard / fast |")
    data = json.loads(lines[-1])
    assert data["size"] == 32 and set(data["pixel_change"]) == {"fast", "standard"}
