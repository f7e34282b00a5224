"""Benchmark submission layouts and file contents."""

import cv2
import numpy as np
import pytest

from ps_jax import fileio
from ps_jax import submission as S


def _disp(seed=0, shape=(5, 7)):
    return (np.random.default_rng(seed).random(shape) * 100 + 0.5).astype(np.float32)


def test_kitti(tmp_path):
    d = _disp()
    p = S.write_kitti(tmp_path, "000003", d)
    assert p == tmp_path / "disp_0" / "000003_10.png"
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (5, 7)
    np.testing.assert_array_equal(raw, np.round(d.astype(np.float64) * 256).astype(np.uint16))
    assert S.kitti_path(tmp_path, "000003_10") == p  # no doubled suffix
    back, valid = fileio.read_kitti_png(p)
    assert np.abs(back - d).max() <= 0.5 / 256 and valid.min() == 1.0


def test_kitti_rejects_path_like_names(tmp_path):
    with pytest.raises(ValueError, match="not a plain file name"):
        S.write_kitti(tmp_path, "../000000", _disp())
    assert list(tmp_path.iterdir()) == []


def test_middlebury(tmp_path):
    d = _disp(1)
    pfm, txt = S.write_middlebury(tmp_path, "Adirondack", d, 0.4321, method="PSJax", split="test", resolution="F")
    assert pfm == tmp_path / "testF" / "Adirondack" / "disp0PSJax.pfm"
    assert txt == tmp_path / "testF" / "Adirondack" / "timePSJax.txt"
    np.testing.assert_array_equal(fileio.read_pfm(pfm), d)
    text = txt.read_text()
    assert float(text) == pytest.approx(0.4321) and text.strip() == "0.432100"
    default_pfm, _ = S.write_middlebury(tmp_path, "Piano", d, 1.0)
    assert default_pfm == tmp_path / "trainingH" / "Piano" / "disp0PromptStereo.pfm"


@pytest.mark.parametrize("kw, msg", [
    ({"method": "Prompt_Stereo"}, "letters and digits"),
    ({"split": "val"}, "split"),
    ({"resolution": "X"}, "resolution"),
])
def test_middlebury_bad_options(tmp_path, kw, msg):
    with pytest.raises(ValueError, match=msg):
        S.write_middlebury(tmp_path, "Piano", _disp(), 1.0, **kw)
    assert list(tmp_path.iterdir()) == []


def test_eth3d(tmp_path):
    d = _disp(2)
    pfm, txt = S.write_eth3d(tmp_path, "delivery_area_1l", d, 0.25)
    assert pfm == tmp_path / "low_res_two_view" / "delivery_area_1l.pfm"
    assert txt == tmp_path / "low_res_two_view" / "delivery_area_1l.txt"
    np.testing.assert_array_equal(fileio.read_pfm(pfm), d)
    key, value = txt.read_text().split()
    assert key == "runtime" and float(value) == 0.25
    assert len(txt.read_text().splitlines()) == 1


def test_writer_dispatch(tmp_path):
    w = S.SubmissionWriter("middlebury", tmp_path, method="M1")
    w.add("Vintage", _disp(), 2.0)
    w2 = S.SubmissionWriter("kitti", tmp_path / "k")
    w2.add("000007", _disp(), 2.0)
    w3 = S.SubmissionWriter("eth3d", tmp_path / "e")
    w3.add("terrains_1s", _disp(), 2.0)
    assert [p.relative_to(tmp_path).as_posix() for p in w.written + w2.written + w3.written] == [
        "trainingH/Vintage/disp0M1.pfm", "trainingH/Vintage/timeM1.txt", "k/disp_0/000007_10.png",
        "e/low_res_two_view/terrains_1s.pfm", "e/low_res_two_view/terrains_1s.txt",
    ]
    with pytest.raises(ValueError, match="unknown submission kind"):
        S.SubmissionWriter("sintel", tmp_path)
    with pytest.raises(ValueError, match=r"\[H,W\]"):
        w2.add("000008", np.zeros((2, 3, 4)), 1.0)


def test_writer_paths_check_names_before_any_file(tmp_path):
    w = S.SubmissionWriter("middlebury", tmp_path, method="Mine", split="training", resolution="H")
    assert w.paths("Piano") == [tmp_path / "trainingH" / "Piano" / "disp0Mine.pfm",
                                tmp_path / "trainingH" / "Piano" / "timeMine.txt"]
    with pytest.raises(ValueError, match="scene 'My Scene' is not a plain file name"):
        w.paths("My Scene")
    with pytest.raises(ValueError, match="letters and digits"):
        S.SubmissionWriter("middlebury", tmp_path, method="my-method").paths("Piano")
    assert S.SubmissionWriter("kitti", tmp_path).paths("000001") == [tmp_path / "disp_0" / "000001_10.png"]
    assert S.SubmissionWriter("eth3d", tmp_path).paths("delivery_area_1l")[0].name == "delivery_area_1l.pfm"
    with pytest.raises(ValueError, match="not a plain file name"):
        S.SubmissionWriter("eth3d", tmp_path).paths("../x")
    assert list(tmp_path.iterdir()) == []
