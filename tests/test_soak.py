"""`bench soak` on a few simulated seconds: the rows and totals come out and the run is real."""

from __future__ import annotations

from robocog.scenario import bundled_scenarios_dir
from robocog.soak_bench import HEADER, run_soak


def test_a_short_soak_prints_rows_of_the_live_roadmap_and_the_totals() -> None:
    lines: list[str] = []
    rows = run_soak(
        bundled_scenarios_dir() / "apartment_tour.toml", hours=0.002, out=lines.append,
        period_s=3.0,
    )
    assert HEADER in lines and any(line.startswith("totals: ") for line in lines)
    assert len(rows) >= 3  # t = 0, every 3 sim s, and the end
    first, last = rows[0], rows[-1]  # 800 samples and the door nodes
    assert first["nodes"] >= 800 and first["edges"] > 800 and first["components"] >= 1
    assert first["failures"] == 0 and 1.0 <= first["ratio_mean"] < 1.1
    assert last["sim_h"] >= 0.002 - 1e-6 and last["distance_m"] > 0.5
    assert last["collisions"] == 0 and last["rss_mb"] > 50
