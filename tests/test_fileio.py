"""Image/disparity formats, atomic writes, colour and error pictures."""

import os
import struct

import cv2
import numpy as np
import pytest

from ps_jax import fileio


# ---------------------------------------------------------------- PFM


def test_pfm_roundtrip_exact_with_inf(tmp_path):
    rng = np.random.default_rng(0)
    a = (rng.random((5, 7)) * 100).astype(np.float32)
    a[1, 2] = np.inf
    p = tmp_path / "d.pfm"
    fileio.write_pfm(p, a)
    b = fileio.read_pfm(p)
    assert b.dtype == np.float32 and b.shape == (5, 7)
    np.testing.assert_array_equal(a, b)


def test_pfm_layout_little_endian_bottom_row_first(tmp_path):
    a = np.arange(6, dtype=np.float32).reshape(2, 3)  # rows [0 1 2], [3 4 5]
    a[0, 1], a[1, 0] = np.inf, -0.0
    p = tmp_path / "d.pfm"
    fileio.write_pfm(p, a)
    raw = p.read_bytes()
    magic, w, h, scale, body = raw.split(maxsplit=4)
    assert (magic, int(w), int(h), float(scale)) == (b"Pf", 3, 2, -1.0)  # negative scale: little-endian
    assert raw.endswith(body) and raw[-len(body) - 1:-len(body)] == b"\n" and len(body) == 24
    vals = struct.unpack("<6f", body)
    assert vals[1:4] == (4.0, 5.0, 0.0) and vals[4] == np.inf and vals[5] == 2.0  # bottom row first
    assert vals[0] == 0.0 and np.signbit(vals[0])
    assert np.signbit(fileio.read_pfm(p)[1, 0])  # -0.0 survives


def test_pfm_reads_the_hand_written_layout_bit_exactly(tmp_path):
    rng = np.random.default_rng(1)
    a = rng.standard_normal((4, 5)).astype(np.float32)
    a[0, 0], a[2, 3], a[3, 4] = np.inf, -np.inf, np.nan
    for scale, order in ((b"-1.0", "<f4"), (b"1.0", ">f4")):
        p = tmp_path / f"h{order[0] == '<'}.pfm"
        p.write_bytes(b"Pf\n5 4\n" + scale + b"\n" + np.ascontiguousarray(a[::-1]).astype(order).tobytes())
        b = fileio.read_pfm(p)
        assert b.dtype == np.float32
        assert b.tobytes() == a.tobytes()  # bit-exact, NaN payload and infinities included


def test_pfm_big_endian_and_three_channels(tmp_path):
    a = np.arange(2 * 2 * 3, dtype=np.float32).reshape(2, 2, 3)
    p = tmp_path / "c.pfm"
    # hand-written big-endian file, scale +1, with the header split over lines
    p.write_bytes(b"PF\n2 2\n1.0\n" + a[::-1].astype(">f4").tobytes())
    b = fileio.read_pfm(p)
    assert b.shape == (2, 2, 3)
    np.testing.assert_array_equal(a, b)
    fileio.write_pfm(tmp_path / "c2.pfm", a)
    np.testing.assert_array_equal(fileio.read_pfm(tmp_path / "c2.pfm"), a)


@pytest.mark.parametrize(
    "content, msg",
    [
        (b"P6\n2 2\n255\n", "not a PFM"),
        (b"", "empty file|not a PFM"),
        (b"Pf\n2 2\n-1.0\n" + b"\0" * 12, "cannot decode PFM"),
        (b"Pf\n2", "cannot decode PFM"),
        (b"Pf\nx 2\n-1.0\n", "cannot decode PFM"),
    ],
)
def test_pfm_bad_files(tmp_path, capfd, content, msg):
    p = tmp_path / "bad.pfm"
    p.write_bytes(content)
    with pytest.raises(fileio.ImageReadError, match=msg) as e:
        fileio.read_pfm(p)
    assert str(p) in str(e.value)
    assert capfd.readouterr().err == ""  # OpenCV's own log lines are kept off stderr


# ---------------------------------------------------------------- KITTI PNG


def test_kitti_png_decode_exact(tmp_path):
    raw = np.array([[0, 256, 513], [65535, 1, 7680]], np.uint16)
    p = tmp_path / "000000_10.png"
    cv2.imwrite(str(p), raw)
    disp, valid = fileio.read_kitti_png(p)
    assert disp.dtype == np.float32 and valid.dtype == np.float32
    np.testing.assert_array_equal(disp, [[0, 1, 513 / 256], [65535 / 256, 1 / 256, 30]])
    np.testing.assert_array_equal(valid, [[0, 1, 1], [1, 1, 1]])
    d128, _ = fileio.read_kitti_png(p, scale=128.0)
    assert d128[0, 1] == 2.0


def test_kitti_png_write_rounding_and_clipping(tmp_path):
    d = np.array([[1.0, 2.5 / 256, 0.0001, -3.0], [300.0, np.nan, np.inf, 12.34]], np.float32)
    p = tmp_path / "k.png"
    fileio.write_kitti_png(p, d)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    # 2.5 rounds to even (2); tiny and negative stay valid at 1; >255.99 clips; non-finite -> 0
    np.testing.assert_array_equal(raw, [[256, 2, 1, 1], [65535, 0, 0, round(12.34 * 256)]])
    fileio.write_kitti_png(p, np.full((1, 2), 5.0), valid=np.array([[1.0, 0.0]]))
    np.testing.assert_array_equal(cv2.imread(str(p), cv2.IMREAD_UNCHANGED), [[1280, 0]])


def test_kitti_png_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    d = (rng.integers(1, 65535, (6, 9)) / 256).astype(np.float32)
    fileio.write_kitti_png(tmp_path / "r.png", d)
    back, valid = fileio.read_kitti_png(tmp_path / "r.png")
    np.testing.assert_array_equal(back, d)
    assert valid.min() == 1.0


def test_kitti_png_rejects_colour(tmp_path):
    p = tmp_path / "rgb.png"
    cv2.imwrite(str(p), np.zeros((2, 2, 3), np.uint16))
    with pytest.raises(fileio.ImageReadError, match="single-channel"):
        fileio.read_kitti_png(p)


# ---------------------------------------------------------------- images


def test_read_image_bgr_to_rgb(tmp_path):
    bgr = np.zeros((2, 3, 3), np.uint8)
    bgr[0, 0] = (10, 20, 30)  # B G R as cv2 stores it
    p = tmp_path / "a.png"
    cv2.imwrite(str(p), bgr)
    rgb = fileio.read_image(p)
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    assert tuple(rgb[0, 0]) == (30, 20, 10)


def test_read_image_gray_rgba_16bit(tmp_path):
    gray = np.array([[0, 100], [200, 255]], np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), gray)
    g = fileio.read_image(tmp_path / "g.png")
    assert g.shape == (2, 2, 3)
    for c in range(3):
        np.testing.assert_array_equal(g[..., c], gray)

    bgra = np.zeros((1, 2, 4), np.uint8)
    bgra[0, 0] = (1, 2, 3, 0)
    bgra[0, 1] = (4, 5, 6, 255)
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    np.testing.assert_array_equal(fileio.read_image(tmp_path / "a.png"), [[[3, 2, 1], [6, 5, 4]]])

    v16 = np.array([[65535, 257 * 100, 128, 129]], np.uint16)
    cv2.imwrite(str(tmp_path / "w.png"), v16)
    # 128/257 = 0.498 -> 0, 129/257 = 0.502 -> 1
    np.testing.assert_array_equal(fileio.read_image(tmp_path / "w.png")[..., 0], [[255, 100, 0, 1]])


def test_read_image_jpeg(tmp_path):
    yy, xx = np.mgrid[0:16, 0:24]
    img = np.stack([xx * 10, yy * 15, 255 - xx * 10], axis=-1).astype(np.uint8)  # smooth BGR ramps
    cv2.imwrite(str(tmp_path / "x.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 100])
    rgb = fileio.read_image(tmp_path / "x.jpg")
    assert rgb.shape == (16, 24, 3)
    assert np.abs(rgb[..., ::-1].astype(int) - img).mean() < 2.0


@pytest.mark.parametrize("kind", ["missing", "garbage", "empty", "folder"])
def test_read_image_errors(tmp_path, kind):
    p = tmp_path / "x.png"
    if kind == "garbage":
        p.write_bytes(b"this is not an image")
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "folder":
        p.mkdir()
    with pytest.raises(fileio.ImageReadError) as e:
        fileio.read_image(p)
    assert isinstance(e.value, ValueError)
    assert e.value.path == str(p) and str(p) in str(e.value)
    expected = {"missing": "not found", "garbage": "cannot decode", "empty": "empty", "folder": "folder"}[kind]
    assert expected in e.value.problem


def test_write_png_roundtrip(tmp_path):
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (5, 4, 3), dtype=np.uint8)
    fileio.write_png(tmp_path / "o.png", rgb)
    np.testing.assert_array_equal(fileio.read_image(tmp_path / "o.png"), rgb)
    with pytest.raises(ValueError):
        fileio.write_png(tmp_path / "f.png", rgb.astype(np.float32))
    assert not (tmp_path / "f.png").exists()


def test_read_disparity_by_extension(tmp_path):
    d = np.array([[1.5, np.inf], [3.0, 4.0]], np.float32)
    fileio.write_pfm(tmp_path / "a.pfm", d)
    np.save(tmp_path / "a.npy", d)
    for name in ("a.pfm", "a.npy"):
        disp, valid = fileio.read_disparity(tmp_path / name)
        np.testing.assert_array_equal(disp, d)
        np.testing.assert_array_equal(valid, [[1, 0], [1, 1]])
    fileio.write_kitti_png(tmp_path / "a.png", d)
    disp, valid = fileio.read_disparity(tmp_path / "a.png")
    np.testing.assert_array_equal(disp, [[1.5, 0], [3, 4]])
    np.testing.assert_array_equal(valid, [[1, 0], [1, 1]])
    with pytest.raises(fileio.ImageReadError, match="unknown disparity format"):
        fileio.read_disparity(tmp_path / "a.txt")


# ---------------------------------------------------------------- atomic writes


def test_atomic_write_success_and_permissions(tmp_path):
    p = tmp_path / "sub" / "f.bin"
    with fileio.atomic_write(p) as f:
        f.write(b"abc")
        assert not p.exists()  # invisible until complete
    assert p.read_bytes() == b"abc"
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask
    assert os.listdir(p.parent) == ["f.bin"]


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_atomic_write_failure_leaves_old_file_and_no_temp(tmp_path, exc):
    p = tmp_path / "f.txt"
    p.write_text("old")
    with pytest.raises(exc):
        with fileio.atomic_write(p, "w") as f:
            f.write("new half")
            raise exc()
    assert p.read_text() == "old"
    assert os.listdir(tmp_path) == ["f.txt"]


def test_failed_writer_leaves_nothing(tmp_path):
    with pytest.raises(ValueError):
        fileio.write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2)))
    assert list(tmp_path.iterdir()) == []


def test_write_npy_and_text(tmp_path):
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    fileio.write_npy(tmp_path / "a.npy", a)
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), a)
    fileio.write_text(tmp_path / "t.txt", "runtime 1.5\n")
    assert (tmp_path / "t.txt").read_bytes() == b"runtime 1.5\n"


# ---------------------------------------------------------------- pictures


def test_colorize_jet_matches_matplotlib_table():
    d = np.array([[10.0, 20.0, 30.0], [15.0, 25.0, np.inf]])
    rgb = fileio.colorize(d)
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    # matplotlib jet: 0 -> (0,0,0.5), 1 -> (0.5,0,0), 0.5 -> index 128
    assert tuple(rgb[0, 0]) == (0, 0, 127)
    assert tuple(rgb[0, 2]) == (127, 0, 0)
    # index 128: x = 128/255 = 0.50196; r = (x-.35)/.31, g = 1, b = 1-(x-.34)/.31
    x = 128 / 255
    expect = ((x - 0.35) / 0.31 * 255, 255, (1 - (x - 0.34) / 0.31) * 255)
    np.testing.assert_allclose(rgb[0, 1], expect, atol=1.0)
    assert tuple(rgb[1, 2]) == (0, 0, 0)  # non-finite painted black


def test_colorize_range_and_masks():
    d = np.array([[0.0, 5.0, 10.0, 100.0]])
    fixed = fileio.colorize(d, vmin=0, vmax=10)
    assert tuple(fixed[0, 3]) == tuple(fixed[0, 2]) == (127, 0, 0)  # clipped at vmax
    masked = fileio.colorize(d, invalid=np.array([[False, False, False, True]]))
    assert tuple(masked[0, 3]) == (0, 0, 0)
    assert tuple(masked[0, 2]) == (127, 0, 0)  # range from the unmasked pixels only
    flat = fileio.colorize(np.full((2, 2), 7.0))
    assert (flat == np.array([0, 0, 127], np.uint8)).all()


def test_colorize_turbo_rgb_order():
    d = np.array([[0.0, 1.0]])
    rgb = fileio.colorize(d, cmap="turbo")
    lut = cv2.applyColorMap(np.array([[0, 255]], np.uint8), cv2.COLORMAP_TURBO)[0, :, ::-1]
    np.testing.assert_array_equal(rgb[0], lut)
    assert rgb[0, 1, 0] > 100 and rgb[0, 1, 2] < 20  # the top of turbo is dark red
    with pytest.raises(ValueError, match="unknown colormap"):
        fileio.colorize(d, cmap="viridis")


def test_error_map_colours():
    gt = np.array([[10.0, 10.0, 10.0], [10.0, np.inf, 200.0]])
    pred = np.array([[10.5, 13.0, 12.0], [np.nan, 5.0, 200.0]])
    valid = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    valid[0, 2] = 1.0
    img = fileio.error_map(pred, gt, valid, threshold=2.0, max_disp=192)
    white, black, navy = fileio.ERROR_COLORS["outlier"], fileio.ERROR_COLORS["good"], fileio.ERROR_COLORS["no_gt"]
    assert img.shape == (2, 3, 3) and img.dtype == np.uint8
    assert tuple(img[0, 0]) == black  # |0.5| <= 2
    assert tuple(img[0, 1]) == white  # 3 > 2
    assert tuple(img[0, 2]) == black  # exactly 2 is not an outlier (strict >)
    assert tuple(img[1, 0]) == white  # NaN prediction inside the mask
    assert tuple(img[1, 1]) == navy  # +inf GT
    assert tuple(img[1, 2]) == navy  # GT >= max_disp
    no_mask = fileio.error_map(pred, gt, np.zeros_like(valid), 2.0)
    assert (no_mask == np.array(navy, np.uint8)).all()
    assert len({white, black, navy}) == 3


# ---------------------------------------------------------------- header sizes and the pixel cap


@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".ppm", ".pgm", ".tif", ".webp"])
def test_image_size_from_the_header(tmp_path, ext):
    a = np.random.default_rng(0).integers(0, 256, (13, 21, 3), dtype=np.uint8)
    p = tmp_path / f"x{ext}"
    assert cv2.imwrite(str(p), a[..., 0] if ext == ".pgm" else a)
    assert fileio.image_size(p) == (21, 13)
    assert fileio.read_image(p).shape == (13, 21, 3)


def test_pixel_cap_refuses_before_decoding(tmp_path):
    p = tmp_path / "x.png"
    cv2.imwrite(str(p), np.zeros((40, 50, 3), np.uint8))
    with pytest.raises(fileio.ImageReadError, match=r"image is 50x40 = 0.0 Mpx, over the limit of 0.001 Mpx") as e:
        fileio.read_image(p, max_pixels=1000)
    assert e.value.path == str(p)
    assert fileio.read_image(p, max_pixels=2000).shape == (40, 50, 3)
    assert fileio.read_image(p, max_pixels=None).shape == (40, 50, 3)
    # a header that declares 30000 x 30000 over a few bytes of data is refused from the header
    raw = bytearray(p.read_bytes())
    raw[16:24] = struct.pack(">II", 30000, 30000)
    p.write_bytes(bytes(raw))
    assert fileio.image_size(p) == (30000, 30000)
    with pytest.raises(fileio.ImageReadError, match=r"30000x30000 = 900.0 Mpx, over the limit of 100 Mpx"):
        fileio.read_image(p)
    with pytest.raises(fileio.ImageReadError, match="over the limit"):
        fileio.read_kitti_png(p)
    with pytest.raises(fileio.ImageReadError, match="over the limit"):
        fileio.read_mask(p)


def test_kitti_png_refuses_8bit(tmp_path):
    p = tmp_path / "000000_10.png"
    cv2.imwrite(str(p), np.full((4, 5), 40, np.uint8))
    with pytest.raises(fileio.ImageReadError, match="an 8-bit PNG is not a disparity map: 16-bit PNG") as e:
        fileio.read_kitti_png(p)
    assert e.value.path == str(p)
    with pytest.raises(fileio.ImageReadError, match="8-bit"):
        fileio.read_disparity(p)


@pytest.mark.parametrize("array", [np.ones((3, 4), bool), np.ones((3, 4), complex), np.array([["a"] * 4] * 3)])
def test_npy_disparity_must_hold_real_numbers(tmp_path, array):
    np.save(tmp_path / "d.npy", array)
    with pytest.raises(fileio.ImageReadError, match="must hold real numbers"):
        fileio.read_disparity(tmp_path / "d.npy")
