"""``demo --view FILE.rrd``, ``--gif`` and ``--still``: a picture of every decision.

The recording is read back with rerun's own reader (``rerun.chunk.RrdReader``): one entry per step on
the ``step`` timeline, under the entity paths ``pickgraph.viewing`` documents. The template
distribution's gantry drives the loop, so the test holds for any backend."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from pickgraph import demo
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.messages import EntityMsg, SceneGraph
from tests.helpers import install_template

pytest.importorskip("rerun", reason="the view extra: pip install 'pickgraph[view]'")


@pytest.fixture
def template(monkeypatch: pytest.MonkeyPatch) -> None:
    install_template(monkeypatch)


def _steps_by_entity(path: Path) -> dict[str, list[int]]:
    """Entity path -> the ``step`` of each row logged there (static rows: none), read with rerun."""
    from rerun.chunk import RrdReader

    out: dict[str, list[int]] = {}
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        steps = batch.column("step").to_pylist() if "step" in batch.schema.names else []
        out.setdefault(chunk.entity_path, []).extend(steps)
    return {entity: sorted(steps) for entity, steps in out.items()}


@pytest.mark.parametrize("rgbd", [False, True])
def test_a_viewed_episode_reads_back_one_entry_per_step(template, planner, tmp_path, rgbd):
    from PIL import Image

    rrd, gif, still = tmp_path / "episode.rrd", tmp_path / "episode.gif", tmp_path / "step1.png"
    options = demo.DemoSettings(
        objects=5, types=2, seed=1, cell="gantry", motion="gantry", rgbd=rgbd, perception="blobs",
        view=rrd, gif=gif, still=still,
    )  # fmt: skip
    lines: list[str] = []
    report = demo.play(options, CellDescription.default(), planner, say=lines.append)
    assert report.completed, lines
    moves = sum(bool(re.match(r"\s+\d+\. ", line)) for line in lines)
    every = list(range(1, moves + 2))  # the moves and the step that found every goal filled

    logged = _steps_by_entity(rrd)
    for entity in ("/world", "/world/table", "/world/workspace"):
        assert entity in logged and logged[entity] == [], entity  # static
    per_step = [
        "/world/cubes", "/world/goals/open", "/world/goals/filled", "/world/scores/objects",
        "/world/scores/goals", "/world/decision", "/decisions",
    ]  # fmt: skip
    if rgbd:
        camera = "/world/cameras/fixed"
        per_step += [camera, f"{camera}/image", f"{camera}/image/detections"]
    for entity in per_step:
        assert logged.get(entity) == every, (entity, logged.get(entity), every)
    assert logged["/world/path"] == every, logged["/world/path"]  # a path per move, cleared at the end

    with Image.open(gif) as animation:
        assert animation.n_frames == len(every) and animation.size[0] == 640
    with Image.open(still) as picture:
        assert picture.format == "PNG" and picture.size[0] == 640


def test_what_the_recording_holds(template, planner, tmp_path):
    """The arrow goes from the chosen cube to its target, the scores label the nodes, the camera's
    picture is placed by its pinhole, and the cubes wear the palette's colours."""
    from rerun.chunk import RrdReader

    rrd = tmp_path / "episode.rrd"
    options = demo.DemoSettings(
        objects=4, types=2, seed=2, cell="gantry", motion="gantry", rgbd=True, perception="blobs", view=rrd
    )
    cell = CellDescription.default()
    assert demo.play(options, cell, planner, say=lambda line: None).completed
    columns: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(rrd).store().stream():
        batch = chunk.to_record_batch()
        into = columns.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if name in ("log_time", "rerun.controls.RowId"):  # nanosecond stamps, ids: not what is shown
                continue
            into.setdefault(name, []).extend(batch.column(name).to_pylist())
    arrows = columns["/world/decision"]
    first = arrows["Arrows3D:labels"][0]
    assert first is not None and "->" in first[0], arrows
    labels = [label for row in columns["/world/scores/objects"]["Points3D:labels"] for label in row or []]
    assert labels and all(re.fullmatch(r"\d\.\d\d", label) for label in labels), labels
    image = columns["/world/cameras/fixed/image"]
    assert {"Pinhole:image_from_camera", "Pinhole:resolution", "EncodedImage:blob"} <= set(image), image
    assert "Transform3D:translation" in columns["/world/cameras/fixed"]
    palette = {int.from_bytes(bytes([*c.rgb, 255]), "big") for c in cell.palette}
    colours = {c for row in columns["/world/cubes"]["Boxes3D:colors"] for c in row}
    assert colours and colours <= palette


def test_an_outline_holds_the_cube_the_camera_draws():
    """``outline`` projects as the ray caster draws: every pixel of the cube lies in its box."""
    from pickgraph.plugins.sim.camera import RayCastCamera
    from pickgraph.viewing.drawing import outline

    cell = CellDescription.default()
    cube = EntityMsg(id="a", kind="object", type=2, position=(0.6, 0.1, cell.table_z_m + 0.01))
    camera = RayCastCamera.of(cell, "fixed", colour_noise=0.0, depth_noise_m=0.0)
    frame = camera.render(SceneGraph(entities=[cube]))
    table = np.abs(frame.colour.astype(int) - np.array(cell.table_rgb)).sum(axis=2) < 60
    v, u = np.nonzero(~table & (frame.colour.astype(int).sum(axis=2) > 40))
    box = outline(frame.camera, cube, cell.cube_edge_m)
    assert box is not None and len(u) > 20
    u0, v0, u1, v1 = box
    assert u0 - 1 <= u.min() and u.max() <= u1 + 1 and v0 - 1 <= v.min() and v.max() <= v1 + 1


@pytest.mark.parametrize(
    ("field", "words"),
    [("view", ["--view", "pip install 'pickgraph[view]'"]), ("gif", ["--gif", "is a directory"])],
)
def test_a_viewer_that_cannot_start_is_a_set_up_error(template, planner, tmp_path, monkeypatch, field, words):
    if field == "view":
        monkeypatch.setitem(sys.modules, "rerun", None)  # as if the view extra were not installed
        target = tmp_path / "episode.rrd"
    else:
        target = tmp_path  # a folder, not a file
    options = demo.DemoSettings(objects=3, types=1, cell="gantry", motion="gantry", **{field: target})
    with pytest.raises(demo.SetUpError) as refused:
        demo.play(options, CellDescription.default(), planner, say=lambda line: None)
    assert all(word in str(refused.value) for word in words), refused.value
