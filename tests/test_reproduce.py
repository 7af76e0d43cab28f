"""`python -m sim.bench.reproduce`: both figures, every variant, the metrics table (shortened runs)."""
import json

import pytest

from sim.bench import reproduce

pytestmark = pytest.mark.slow      # its module-scoped reproduction takes several seconds


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    assert reproduce.main(["--out", str(out), "--duration", "2", "--no-variant-plots"]) == 0
    return out


def test_figures_are_rendered(out_dir):
    for name in ("fig4", "fig5"):
        png = out_dir / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.stat().st_size > 50_000          # six drawn panels, not an empty canvas


def test_metrics_table_covers_every_variant(out_dir):
    table = json.loads((out_dir / "metrics.json").read_text())
    assert set(table) == {"fig4", "fig5"}
    for fig, rows in table.items():
        assert [r["variant"] for r in rows] == list(reproduce.variants_for(fig))
        for r in rows:
            assert r["curv. viol."] == 0
            assert r["max |u|/ū"] <= 1.0 + 1e-12
    md = (out_dir / "metrics.md").read_text()
    assert md.count("| variant |") == 2
    assert "literal-eq13" in md and "adaptive-unlatched" in md


def test_variants_run_with_their_options(out_dir):
    expected = {"adaptive": ("adaptive", "default"), "gamma=1": (1.0, "default"), "gamma=2": (2.0, "default"),
                "literal-eq13": ("adaptive", "literal"), "adaptive-unlatched": ("adaptive-unlatched", "default")}
    for fig, mission in (("fig4", "paper_circle"), ("fig5", "paper_lissajous")):
        for variant, (gamma, reactive) in expected.items():
            summary = json.loads((out_dir / fig / variant / "summary.json").read_text())
            assert summary["mission"] == mission
            assert summary["options"]["gamma"] == gamma
            assert summary["options"]["reactive"] == reactive
            assert summary["sim_time_s"] == pytest.approx(2.0)
    fig5 = json.loads((out_dir / "fig5" / "adaptive" / "summary.json").read_text())
    assert fig5["options"]["avoidance"] == "paper"       # inter-robot avoidance on (DSCVF.md section 6)
    sym = json.loads((out_dir / "fig5" / "symmetric-avoidance" / "summary.json").read_text())
    assert sym["options"]["avoidance"] == "symmetric"
