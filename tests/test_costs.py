"""fluonerf-costs: the figures derived from the measured medians, and the table they are printed in.

What a cost is is measured by the command itself (never by a timed test); here the arithmetic on
given medians is checked exactly.
"""

from __future__ import annotations

import pytest

from fluonerf_ns.bench.costs import format_table, summarise, viewer_image_size


def _measured():
    return {
        "rays_per_batch": 1000,
        "training": {
            "display": {"skip": (0.4, 0.8), "all_heads": (0.5, 1.0)},
            "lightstage": {"skip": (0.5, 1.0), "all_heads": (1.0, 2.0)},
        },
        "render": {"wall_s": 0.2, "cpu_s": 0.4, "rays": 2000, "width": 50, "height": 40},
        "compose": (0.01, 0.02),
        "viewer": {
            "full_render": (3.0, 6.0), "fit": (0.01, 0.02), "recompose": (0.02, 0.04), "encode": (0.005, 0.01),
            "light_change": (0.035, 0.07), "width": 512, "height": 384, "rays": 512 * 384, "light": "LED peak",
        },
    }


def test_summary_ratios_per_ray_costs_and_k_lights_follow_from_the_medians():
    summary = summarise(_measured(), num_lights=4)
    assert summary["ratio_12_vs_3_skip_wall"] == pytest.approx(0.5 / 0.4)
    assert summary["ratio_12_vs_3_all_heads_cpu"] == pytest.approx(2.0 / 1.0)
    assert summary["skip_speedup_lightstage_wall"] == pytest.approx(2.0)
    assert summary["skip_speedup_display_cpu"] == pytest.approx(1.25)
    # training per ray: the 12-primary skipping iteration over its rays; rendering: the view over its pixels
    assert summary["train_ms_per_ray_wall"] == pytest.approx(1000 * 0.5 / 1000)
    assert summary["render_ms_per_ray_cpu"] == pytest.approx(1000 * 0.4 / 2000)
    assert summary["render_vs_train_per_ray_wall"] == pytest.approx((0.2 / 2000) / (0.5 / 1000))
    # K lights: one field evaluation and K compositions, against one light and against K renders
    assert summary["k_lights_frame_s_wall"] == pytest.approx(0.2 + 4 * 0.01)
    assert summary["k_lights_vs_one_cpu"] == pytest.approx((0.4 + 4 * 0.02) / (0.4 + 0.02))
    assert summary["k_lights_vs_k_renders_wall"] == pytest.approx((0.2 + 4 * 0.01) / (4 * (0.2 + 0.01)))


def test_table_has_one_row_per_cost_with_wall_and_cpu_columns():
    measured = _measured()
    result = {"measured": measured, "summary": summarise(measured, 4), "settings": {"num_lights": 4}}
    lines = format_table(result).splitlines()
    assert lines[0] == "| cost | wall | CPU | unit | note |"
    assert len(lines) == 2 + 4 + 2 + 3 + 4 + 1 + 4
    assert all(line.count("|") == 6 for line in lines)
    assert "| 12 vs 3 primaries, skipping | 1.25 | 1.25 | × | goal ≤ 1.5× |" in lines
    assert "| training, 12 primaries (lightstage), all heads | 1 | 2 | s/iteration | 1000 rays/batch |" in lines
    assert "| 4 lights per frame against one | 1.143 | 1.143 | × |  |" in lines
    assert "| viewer: light change, in process (512×384) | 0.035 | 0.07 | s | browser not included |" in lines


def test_viewer_frame_size_is_max_res_along_the_longer_side():
    assert viewer_image_size(512, 4 / 3) == (384, 512)
    assert viewer_image_size(512, 0.5) == (512, 256)


def test_the_cost_table_becomes_a_run_record_with_the_same_rows(tmp_path):
    from fluonerf_ns.bench.costs import CostsCommand
    from fluonerf_ns.utils.records import read_records

    measured = _measured()
    result = {"measured": measured, "summary": summarise(measured, 4), "settings": {"num_lights": 4},
              "machine": {"torch_threads": 1}}
    CostsCommand(output_dir=tmp_path, num_lights=4).write_record(result)
    [record] = read_records(tmp_path)
    assert record.section == "Costs" and record.columns == ["cost", "wall", "CPU", "unit", "note"]
    assert len(record.rows) == len(format_table(result).splitlines()) - 2
    assert ["12 vs 3 primaries, skipping", 1.25, 1.25, "×", "goal ≤ 1.5×"] in record.rows
    assert ["4 lights per frame against one", 1.143, 1.143, "×", ""] in record.rows
    assert record.command.startswith("fluonerf-costs")
