"""Map loading, dataset folders and Moving AI files."""

import numpy as np
import pytest
from PIL import Image

import tkheur
from tkheur.grid.maps import MapError, dataset_files, read_movingai_map, read_movingai_scen


def _save(path, arr, mode):
    Image.fromarray(arr, mode).save(path)


def test_load_map_gray_rgb_rgba_threshold(tmp_path):
    gray = np.array([[0, 127, 128, 255]], np.uint8)
    _save(tmp_path / "g.png", gray, "L")
    np.testing.assert_array_equal(tkheur.load_map(tmp_path / "g.png"), [[False, False, True, True]])
    rgb = np.zeros((1, 4, 3), np.uint8)
    rgb[0, :, :] = gray[0, :, None]
    _save(tmp_path / "c.png", rgb, "RGB")
    np.testing.assert_array_equal(tkheur.load_map(tmp_path / "c.png"), [[False, False, True, True]])
    rgba = np.concatenate([rgb, np.full((1, 4, 1), 255, np.uint8)], axis=2)
    _save(tmp_path / "a.png", rgba, "RGBA")
    m = tkheur.load_map(tmp_path / "a.png")
    assert m.dtype == bool and m.shape == (1, 4)
    np.testing.assert_array_equal(m, [[False, False, True, True]])


def test_load_map_errors(tmp_path):
    with pytest.raises(MapError, match="no such file"):
        tkheur.load_map(tmp_path / "missing.png")
    (tmp_path / "text.png").write_text("not an image")
    with pytest.raises(MapError, match="not an image"):
        tkheur.load_map(tmp_path / "text.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(MapError):
        tkheur.load_map(tmp_path / "empty.png")
    _save(tmp_path / "ok.png", np.zeros((50, 50), np.uint8), "L")
    data = (tmp_path / "ok.png").read_bytes()
    (tmp_path / "trunc.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(MapError):
        tkheur.load_map(tmp_path / "trunc.png")
    with pytest.raises(MapError, match="folder"):
        tkheur.load_map(tmp_path)


def test_dataset_numeric_order_and_errors(tmp_path):
    folder = tmp_path / "forest" / "validation"
    folder.mkdir(parents=True)
    for n in (10, 2, 1, 100):
        _save(folder / f"{n}.png", np.full((3, 3), 255, np.uint8), "L")
    assert [f.name for f in dataset_files(tmp_path, "forest", "validation")] == ["1.png", "2.png", "10.png", "100.png"]
    assert len(tkheur.load_dataset(tmp_path, "forest", "validation", limit=2)) == 2
    with pytest.raises(MapError, match="unknown environment"):
        dataset_files(tmp_path, "jungle", "validation")
    with pytest.raises(MapError, match="no such folder"):
        dataset_files(tmp_path, "mazes", "validation")
    (tmp_path / "mazes" / "train").mkdir(parents=True)
    with pytest.raises(MapError, match="no .png"):
        dataset_files(tmp_path, "mazes", "train")
    with pytest.raises(MapError, match="no such dataset folder"):
        dataset_files(tmp_path / "nope", "forest", "train")


def test_real_dataset_layout(data_dir):
    for env in tkheur.ENVS:
        files = dataset_files(data_dir, env, "validation")
        assert [f.name for f in files[:3]] == ["800.png", "801.png", "802.png"] and len(files) == 100
    m = tkheur.load_map(dataset_files(data_dir, "single_bugtrap", "train")[0])  # RGBA files
    assert m.shape == (201, 201) and m.dtype == bool and 0.8 < m.mean() < 1.0


def test_movingai_files(tmp_path):
    (tmp_path / "t.map").write_text("type octile\nheight 2\nwidth 3\nmap\n.T@\nG..\n")
    np.testing.assert_array_equal(read_movingai_map(tmp_path / "t.map"), [[True, False, False], [True, True, True]])
    (tmp_path / "t.map.scen").write_text("version 1\n0\tt.map\t3\t2\t0\t0\t2\t1\t2.41421356\n\n// citation\nfoo bar\n")
    sc = read_movingai_scen(tmp_path / "t.map.scen")
    assert (
        len(sc) == 1 and sc[0].start == (0, 0) and sc[0].goal == (1, 2) and sc[0].optimal == pytest.approx(2.41421356)
    )
    (tmp_path / "bad.map").write_text("hello\n")
    with pytest.raises(MapError, match="Moving AI"):
        read_movingai_map(tmp_path / "bad.map")


def test_movingai_arena_optimal_lengths(movingai_dir):
    """Octile optimal lengths (no corner cutting) are reproduced by astar and dijkstra within 1e-4."""
    free = read_movingai_map(movingai_dir / "arena.map")
    scen = read_movingai_scen(movingai_dir / "arena.map.scen")
    assert len(scen) == 130
    for s in scen:
        for planner, h in [("astar", "octile"), ("astar", "euclid"), ("dijkstra", "zero")]:
            res = tkheur.plan(free, s.start, s.goal, planner, h, corner_cutting=False)
            assert res.found and abs(res.cost - s.optimal) < 1e-4, (s, planner, res.cost)
            assert tkheur.is_valid_path(free, res.path, s.start, s.goal, corner_cutting=False)
