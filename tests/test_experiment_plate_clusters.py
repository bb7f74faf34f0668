"""plate-clusters end to end (--quick): the lab's concepts against the full set and the search for
the best grouping per k, read back from the run file and the Rerun recording."""

from __future__ import annotations

import numpy as np
from rerun.chunk import RrdReader

from labrig.commands.run import run_experiment
from labrig.store import iter_run_files, open_run


def test_plate_clusters_quick_run(tmp_path, capsys):
    assert run_experiment("plate-clusters", ["--quick", "--out", str(tmp_path),
                                             "--live", "save"]) == 0
    out = capsys.readouterr().out
    assert "Closest to the full set among the lab's concepts" in out
    (path,) = list(iter_run_files(tmp_path))
    with open_run(path) as run:
        assert run.status == "completed"
        res = run.results
        arrays, attrs, m = res.arrays, res.array_attrs, res.metrics
        rows = list(attrs["concept_ratio"]["rows"])
        assert rows == ["full set", "Ver. 1", "Ver. 2", "Ver. 3", "Ver. 4"]
        ratio = arrays["concept_ratio"]
        assert ratio.shape == (5, 6)
        np.testing.assert_allclose(ratio[0], 1.0, rtol=1e-12)
        # the full set's measures are >= every concept's, mode by mode
        assert np.all(ratio[1:] <= 1.0 + 1e-12) and np.all(ratio >= 0)
        hsv = arrays["concept_hsv"]
        assert np.all(hsv[1:] <= hsv[0] * (1 + 1e-12))
        exact = arrays["concept_hsv_exact"]
        assert np.all(exact[1:] <= exact[0] * (1 + 1e-9))
        assert m["hsv_dominance_violation"].value <= 1e-9
        np.testing.assert_array_equal(arrays["concept_units"], [25, 9, 10, 2, 5])
        for key in ("full_set", "ver1", "ver2", "ver3", "ver4"):
            assert 0 <= m[f"score_{key}"].value <= 1 + 1e-12
        assert abs(m["score_full_set"].value - 1) < 1e-12
        # the search: k = 2..12, scores in (0, 1], non-decreasing in k (the searched score)
        table = arrays["search"]
        assert attrs["search"]["columns"] == ["k", "score_approx", "score_exact",
                                              "worst_mode_ratio"]
        np.testing.assert_array_equal(table[:, 0], np.arange(2, 13))
        assert np.all(np.diff(table[:, 1]) >= -1e-12)
        assert np.all((table[:, 2] > 0) & (table[:, 2] <= 1 + 1e-12))
        np.testing.assert_allclose(table[:, 1], table[:, 2], rtol=0.05)
        labels = arrays["search_labels"]
        assert labels.shape == (11, 25)
        assert [len(set(row)) for row in labels] == list(range(2, 13))
        # a grouping into 9 units found by the search is at least as good as the lab's Ver. 1
        assert table[7, 1] >= m["score_ver1"].value * 0.98
        conclusions = [e.message for e in run.events if e.kind == "conclusion"]
        assert any(c.startswith("Closest to the full set") for c in conclusions)
        assert run.headline is not None
    folder = path.parent
    for name in ("concepts_map.png", "controllability_per_mode.png", "search.png",
                 "best_groupings.png"):
        assert (folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    entities = {c.entity_path for c in RrdReader(str(folder / "run.rrd")).stream()}
    assert "/clusters/concepts/ver1/units" in entities
    assert "/clusters/search/k12/units" in entities
