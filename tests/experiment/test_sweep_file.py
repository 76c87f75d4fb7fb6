"""The sweep file, the search space and the paths into a scenario: what they accept, what they
refuse (naming the field), and the runs a sweep expands to."""

from __future__ import annotations

import pytest
import tomli_w

from hil import scenario
from hil.experiment import points, space_file, sweep_file
from hil.experiment.doc_paths import PathError, assign
from hil.experiment.sweep_file import SweepError


def _sweep(**doc: object) -> sweep_file.Sweep:
    return sweep_file.parse({"base": "square", **doc})


def test_paths_set_a_robots_gain_by_id_every_followers_gain_and_make_missing_tables() -> None:
    doc, _ = scenario.document("square")
    assert assign(doc, "robots.2.gains.alpha", 3.0) == 1
    assert next(r for r in doc["robots"] if r["id"] == 2)["gains"] == {"alpha": 3.0}
    # every robot whose law has the gain: the three consensus followers, not the APF leader
    assert assign(doc, "robots.*.gains.gamma", 1.5) == 3
    assert "gamma" not in next(r for r in doc["robots"] if r["role"] == "leader").get("gains", {})
    assert assign(doc, "network.loss", 0.25) == 1 and doc["network"] == {"loss": 0.25}
    sc = scenario.parse(doc, "square")
    assert sc.robot(2).gains.alpha == 3.0 and sc.robot(1).gains.gamma == 1.5 and sc.network.default.loss == 0.25
    for bad, why in (("robots.9.gains.alpha", "no robot with id 9"), ("obstacles.7.radius", "no element 7"),
                     ("dt_s.x", "is a value"), ("robots.1", "is an array")):  # fmt: skip
        with pytest.raises(PathError, match=why):
            assign(doc, bad, 1.0)


AXES = [
    {"path": "network.loss", "range": {"start": 0.0, "stop": 0.3, "step": 0.1}},
    {"path": "graph.edges", "values": [[[1, 2], [2, 1]], [[1, 3]]], "labels": ["pair", "one"]},
    {"path": "robots.*.gains.alpha", "random": {"dist": "loguniform", "low": 0.5, "high": 2.0, "n": 2}},
]


def test_axes_expand_in_order_with_ranges_labels_and_seeded_draws() -> None:
    sw = _sweep(seeds=3, axes=AXES)
    assert sw.axes[0].values == (0.0, 0.1, 0.2, 0.3) and sw.axes[1].labels == ("pair", "one") and not sw.axes[1].numeric
    assert all(0.5 <= v <= 2.0 for v in sw.axes[2].values)
    assert sw.runs == 4 * 2 * 2 * 3
    pts = list(points.expand(sw))
    assert [p.index for p in pts] == list(range(sw.runs))
    assert [p.seed for p in pts[:4]] == [0, 1, 2, 0]  # the seed fastest, the first axis slowest
    assert pts[-1].values[0] == 0.3 and pts[0].values[0] == 0.0
    # the draws are the file's: the same file draws the same values, another draw_seed others
    assert _sweep(axes=AXES).axes[2].values == sw.axes[2].values
    assert _sweep(axes=AXES, draw_seed=1).axes[2].values != sw.axes[2].values


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        ({"basis": "square"}, "basis"),
        ({"seeds": 0}, "seeds"),
        ({"seeds": [1, 1]}, "seeds"),
        ({"metrics": ["speed"]}, "metrics[0]"),
        ({"axes": [{"path": "network.loss"}]}, "axes[0]"),
        ({"axes": [{"path": "network.loss", "values": []}]}, "axes[0].values"),
        ({"axes": [{"path": "network.loss", "range": {"start": 1, "stop": 0, "step": 1}}]}, "axes[0].range"),
        ({"axes": [{"path": "a", "random": {"dist": "beta", "n": 2}}]}, "axes[0].random.dist"),
        ({"axes": [{"path": "a", "random": {"dist": "uniform", "low": 2, "high": 1, "n": 2}}]}, "axes[0].random.high"),
        ({"axes": [{"path": "a", "values": [1, 2], "labels": ["x"]}]}, "axes[0].labels"),
        ({"axes": [{"path": "a", "values": [1]}, {"path": "a", "values": [2]}]}, "axes"),
    ],
)
def test_a_bad_sweep_file_names_its_field(doc: dict[str, object], field: str) -> None:
    with pytest.raises(SweepError) as e:
        sweep_file.parse({"base": "square", **doc} if "basis" not in doc else doc)
    assert str(e.value).startswith(f"{field}:")


def test_a_path_the_base_does_not_have_is_the_files_error_a_value_it_refuses_is_the_runs() -> None:
    with pytest.raises(SweepError, match=r"^axes\[0\]\.path: 'robots\.7\.gains\.alpha': no robot with id 7"):
        points.check_paths(_sweep(axes=[{"path": "robots.7.gains.alpha", "values": [1.0]}]))
    sw = _sweep(axes=[{"path": "network.loss", "values": [0.1, 2.0]}])
    points.check_paths(sw)  # 2.0 is a value: the loader refuses it, for that run only
    doc, name = points.document(sw, list(points.expand(sw))[1])
    with pytest.raises(scenario.ScenarioError, match="network.loss"):
        scenario.parse(doc, name)


def test_the_search_space_takes_ranges_and_choices_and_names_a_bad_field(tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "s.toml"
    p.write_text('[[params]]\npath = "a"\nlow = 0.1\nhigh = 2\nlog = true\n[[params]]\npath = "b"\nchoices = [1, 2]\n')
    space = space_file.load(str(p))
    assert space["a"].log and space["a"].low == 0.1 and list(space["b"].choices) == [1, 2]
    p.write_text('[[params]]\npath = "a"\nlow = 0.0\nhigh = 2\nlog = true\n')
    with pytest.raises(SweepError, match=r"^params\[0\]\.high: .*log needs low > 0"):
        space_file.load(str(p))


def test_a_sweep_can_size_a_generated_fleet_and_move_a_fault(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``scale_n`` regenerates a scale-N base at each size; ``faults.0.at_s`` moves the base's fault."""
    sw = sweep_file.parse({"base": "scale-4", "axes": [{"path": "scale_n", "values": [3, 6]}]})
    points.check_paths(sw)
    sizes = [len(scenario.parse(*points.document(sw, p)).robots) for p in points.expand(sw)]
    assert sizes == [3, 6]
    with pytest.raises(SweepError, match=r"^axes\[0\]\.path: scale_n needs a generated base"):
        points.check_paths(sweep_file.parse({"base": "square", "axes": [{"path": "scale_n", "values": [3]}]}))
    base = tmp_path / "k.toml"
    base.write_text(scenario_text_with_a_kill())
    sweep = tmp_path / "k.sweep.toml"
    sweep.write_text('base = "k.toml"\n[[axes]]\npath = "faults.0.at_s"\nvalues = [2.0, 5.0]\n')
    sw = sweep_file.load(str(sweep))  # the base is found beside the sweep file
    points.check_paths(sw)
    at = [scenario.parse(*points.document(sw, p)).faults[0].at_s for p in points.expand(sw)]
    assert at == [2.0, 5.0]


def scenario_text_with_a_kill() -> str:
    doc, _ = scenario.document("square")
    doc["faults"] = [{"robot": 2, "at_s": 3.0, "kind": "kill"}]
    return tomli_w.dumps(doc)
