"""The cell description: defaults, JSON and TOML files, and its refusals."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pickgraph.proto.cell import (
    HAND_LINK,
    CellDescription,
    CellError,
    TypeColour,
    load_cell,
    parse_cell,
    pose_matrix,
    save_cell,
)
from pickgraph.proto.messages import Pose

CELL_TOML = """
cube_edge_m = 0.025
table_z_m = 0.1

[[palette]]
name = "red"
rgb = [220, 30, 30]

[[palette]]
name = "blue"
rgb = [30, 60, 220]

[[cameras]]
name = "top"
width = 320
height = 240
intrinsics = { fx = 300, fy = 300, cx = 160, cy = 120 }
pose = { position = [0.5, 0, 1], orientation = [0, 1, 0, 0] }

[[cameras]]
name = "wrist"
width = 320
height = 240
intrinsics = { fx = 250.0, fy = 250.0, cx = 160.0, cy = 120.0 }
mount_link = "panda_hand"
mount_pose = { position = [0.05, 0, 0] }
"""


def test_the_default_cell_has_a_fixed_camera_that_sees_the_whole_workspace_and_a_wrist_camera():
    cell = CellDescription.default()
    (fixed,) = cell.fixed_cameras()
    assert [c.mount_link for c in cell.wrist_cameras()] == [HAND_LINK]
    info = fixed.camera_info()
    world_to_camera = np.linalg.inv(pose_matrix(info.pose))
    top = cell.table_z_m + cell.max_stack_m
    for x, y, z in itertools.product(cell.workspace_x_m, cell.workspace_y_m, (cell.table_z_m, top)):
        px, py, depth, _ = world_to_camera @ [x, y, z, 1.0]
        u = info.intrinsics.fx * px / depth + info.intrinsics.cx
        v = info.intrinsics.fy * py / depth + info.intrinsics.cy
        assert depth > 0 and 0 <= u < fixed.width and 0 <= v < fixed.height, (x, y, z)


def test_json_round_trip(tmp_path: Path):
    cell = CellDescription.default()
    save_cell(cell, tmp_path / "cell.json")
    assert load_cell(tmp_path / "cell.json") == cell


def test_toml_file_reads_with_integers_and_inline_tables(tmp_path: Path):
    (tmp_path / "cell.toml").write_text(CELL_TOML)
    cell = load_cell(tmp_path / "cell.toml")
    assert cell.cube_edge_m == 0.025
    assert [c.name for c in cell.palette] == ["red", "blue"]
    assert cell.camera("top").intrinsics.fx == 300.0
    assert cell.camera("wrist").is_wrist
    save_cell(cell, tmp_path / "again.json")
    assert load_cell(tmp_path / "again.json") == cell


def _refusal(tmp_path: Path, change: dict) -> CellError:
    data = {**json.loads(CellDescription.default().model_dump_json()), **change}
    (tmp_path / "cell.json").write_text(json.dumps(data))
    with pytest.raises(CellError) as caught:
        load_cell(tmp_path / "cell.json")
    return caught.value


def test_negative_edge_is_refused_naming_the_field(tmp_path: Path):
    error = _refusal(tmp_path, {"cube_edge_m": -0.02})
    assert (error.code, error.field) == ("bad_cell", "cube_edge_m")
    assert "\n" not in str(error)


def test_two_types_of_one_colour_are_refused(tmp_path: Path):
    palette = [{"name": "red", "rgb": [220, 30, 30]}, {"name": "scarlet", "rgb": [230, 40, 25]}]
    error = _refusal(tmp_path, {"palette": palette})
    assert (error.code, error.field) == ("bad_cell", "palette.1")
    assert "scarlet" in error.message and "red" in error.message


def test_a_grey_type_and_duplicate_names_are_refused(tmp_path: Path):
    grey = _refusal(tmp_path, {"palette": [{"name": "grey", "rgb": [128, 128, 120]}]})
    assert grey.field == "palette.0.rgb"
    twice = [{"name": "red", "rgb": [220, 30, 30]}, {"name": "red", "rgb": [30, 60, 220]}]
    assert _refusal(tmp_path, {"palette": twice}).field == "palette"


def test_a_camera_is_fixed_or_on_a_link(tmp_path: Path):
    cameras = json.loads(CellDescription.default().model_dump_json())["cameras"]
    both = {**cameras[1], "pose": cameras[0]["pose"]}
    assert _refusal(tmp_path, {"cameras": [both]}).field == "cameras.0.pose"
    no_mount_pose = {**cameras[1], "mount_pose": None}
    assert _refusal(tmp_path, {"cameras": [no_mount_pose]}).field == "cameras.0.mount_pose"


def test_unreadable_files_are_refused(tmp_path: Path):
    (tmp_path / "cell.toml").write_text("cube_edge_m = [")
    with pytest.raises(CellError, match="bad_cell: path"):
        load_cell(tmp_path / "cell.toml")
    with pytest.raises(CellError, match="neither"):
        load_cell(tmp_path / "cell.yaml")
    with pytest.raises(CellError, match="cannot read"):
        load_cell(tmp_path / "missing.json")


def test_wrist_camera_pose_is_link_pose_times_mount_pose():
    wrist = CellDescription.default().camera("wrist")
    with pytest.raises(CellError) as caught:
        wrist.camera_info()
    assert caught.value.code == "missing_link_pose"
    # The hand pointing straight down (turned half a turn about x) above (0.5, 0, 0.5).
    link = Pose(position=(0.5, 0.0, 0.5), orientation=(0.0, 1.0, 0.0, 0.0))
    camera = wrist.camera_info(link).pose
    assert wrist.mount_pose is not None
    expected = pose_matrix(link) @ pose_matrix(wrist.mount_pose)
    np.testing.assert_allclose(pose_matrix(camera), expected, atol=1e-9)
    # Its optical axis (camera z) points down.
    np.testing.assert_allclose(pose_matrix(camera)[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
    with pytest.raises(CellError, match="fixed"):
        CellDescription.default().camera("fixed").camera_info(link)
    with pytest.raises(CellError) as unknown:
        CellDescription.default().camera("ceiling")
    assert unknown.value.code == "unknown_camera"


def test_with_palette_revalidates():
    cell = CellDescription.default()
    assert cell.with_palette(cell.palette[:2]).colours == cell.colours[:2]
    clash = [TypeColour(name="a", rgb=(220, 30, 30)), TypeColour(name="b", rgb=(220, 45, 30))]
    with pytest.raises(CellError):
        cell.with_palette(clash)
    assert math.isclose(TypeColour(name="r", rgb=(255, 0, 0)).hue_deg, 0.0)


def test_the_tallest_stack_holds_at_least_one_cube():
    assert CellDescription().max_stack_cubes == 9
    assert CellDescription(cube_edge_m=0.025).max_stack_cubes == 7
    with pytest.raises(CellError) as refused:
        parse_cell({"cube_edge_m": 0.05, "max_stack_m": 0.04})
    assert refused.value.field == "max_stack_m"
