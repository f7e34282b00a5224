"""Files: image, disparity and mask formats, atomic writes, and the disparity and
bad-pixel pictures.

Readers return NumPy arrays in the conventions of the evaluation pipeline:
images are ``uint8 [H, W, 3]`` RGB, disparities ``float32 [H, W]`` in pixels
(left view). Every writer goes through :func:`atomic_write`, so a file on disk
is either complete or absent.
"""

from __future__ import annotations

import contextlib
import glob
import os
import struct
import tempfile
from pathlib import Path
from typing import IO, Iterator

import cv2
import numpy as np

from .metrics import eval_mask

__all__ = [
    "ImageReadError",
    "MAX_PIXELS",
    "image_size",
    "read_image",
    "read_mask",
    "read_pfm",
    "write_pfm",
    "read_kitti_png",
    "write_kitti_png",
    "read_disparity",
    "write_npy",
    "write_png",
    "write_text",
    "atomic_write",
    "colorize",
    "error_map",
    "ERROR_COLORS",
]


class ImageReadError(ValueError):
    """A file that is missing, unreadable or not in the expected format.

    Attributes
    ----------
    problem : str
        What went wrong, without the path.
    path : str
        The offending file.
    """

    def __init__(self, problem: str, path: str | os.PathLike):
        self.problem = problem
        self.path = str(path)
        super().__init__(f"{problem} ({self.path})")


# ---------------------------------------------------------------------------
# atomic writing


def _umask() -> int:
    # os.umask can only be read by setting it; restore immediately.
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_tmp(path: str | os.PathLike) -> list:
    """Remove the hidden ``.<name>.<pid>.*.tmp`` siblings of ``path`` whose writer is
    gone (killed mid-write); returns the removed paths. Folders too (see convert)."""
    import shutil

    path = Path(path)
    removed = []
    if not path.parent.is_dir():
        return removed
    for p in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        pid = p.name[len(path.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and _alive(int(pid)):
            continue
        with contextlib.suppress(OSError):
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
            removed.append(p)
    return removed


def fsync_dir(folder: str | os.PathLike) -> None:
    """Make a rename in ``folder`` durable (best effort where directories cannot be opened)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb", **kwargs) -> Iterator[IO]:
    """Open a temporary file next to ``path``; move it into place on success.

    The parent folder is created if needed. The data is fsynced before the rename,
    and temporary files left by a killed writer of the same ``path`` are removed.
    On any exception (including KeyboardInterrupt) the temporary file is removed
    and ``path`` is left as it was before the call.

    Parameters
    ----------
    path : path-like
        Final destination.
    mode : str
        ``"wb"`` or ``"w"`` (text; ``kwargs`` such as ``newline`` go to ``open``).
    """
    if "r" in mode or "a" in mode or "+" in mode:
        raise ValueError(f"atomic_write only supports write modes, got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_tmp(path)
    # the writer's pid in the name tells a later writer whether this file is stale
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates 0600 files; give the result ordinary permissions.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write a binary file atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write a text file atomically (UTF-8, ``\\n`` line ends)."""
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(text)


# ---------------------------------------------------------------------------
# images


def _read_bytes(path: str | os.PathLike) -> bytes:
    p = Path(path)
    try:
        return p.read_bytes()
    except FileNotFoundError:
        raise ImageReadError("file not found", p) from None
    except IsADirectoryError:
        raise ImageReadError("is a folder, not a file", p) from None
    except PermissionError:
        raise ImageReadError("permission denied", p) from None
    except OSError as e:
        raise ImageReadError(f"cannot read file: {e.strerror or e}", p) from None


#: Default cap on decoded pixels (width x height): 100 Mpx, a 12500x8000 photo; a small
#: compressed file can declare a huge size (a 389 KB PNG that decodes to 1.2 GB).
MAX_PIXELS = 100_000_000


def _png_size(d: bytes):
    if d[12:16] != b"IHDR" or len(d) < 24:
        return None
    return struct.unpack(">II", d[16:24])


def _jpeg_size(d: bytes):
    # walk the marker segments up to the first start-of-frame (SOF0..SOF15 but DHT/JPG/DAC)
    i, n = 2, len(d)
    while i + 4 <= n:
        if d[i] != 0xFF:
            return None
        m = d[i + 1]
        if m == 0xFF:
            i += 1
            continue
        if m in (0xD8, 0x01) or 0xD0 <= m <= 0xD7:
            i += 2
            continue
        seg = struct.unpack(">H", d[i + 2:i + 4])[0]
        if 0xC0 <= m <= 0xCF and m not in (0xC4, 0xC8, 0xCC):
            if i + 9 > n:
                return None
            h, w = struct.unpack(">HH", d[i + 5:i + 9])
            return w, h
        i += 2 + seg
    return None


def _bmp_size(d: bytes):
    if len(d) < 26:
        return None
    hsize = struct.unpack("<I", d[14:18])[0]
    if hsize == 12:
        w, h = struct.unpack("<HH", d[18:22])
    else:
        w, h = struct.unpack("<ii", d[18:26])
    return abs(w), abs(h)


def _pnm_size(d: bytes):
    tokens, pos = [], 2
    while len(tokens) < 2 and pos < len(d):
        while pos < len(d) and d[pos:pos + 1].isspace():
            pos += 1
        if d[pos:pos + 1] == b"#":
            while pos < len(d) and d[pos:pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(d) and not d[pos:pos + 1].isspace():
            pos += 1
        tokens.append(d[start:pos])
    try:
        return int(tokens[0]), int(tokens[1])
    except (ValueError, IndexError):
        return None


def _webp_size(d: bytes):
    kind = d[12:16]
    if kind == b"VP8 " and len(d) >= 30:
        w, h = struct.unpack("<HH", d[26:30])
        return w & 0x3FFF, h & 0x3FFF
    if kind == b"VP8L" and len(d) >= 25:
        b = int.from_bytes(d[21:25], "little")
        return (b & 0x3FFF) + 1, ((b >> 14) & 0x3FFF) + 1
    if kind == b"VP8X" and len(d) >= 30:
        return int.from_bytes(d[24:27], "little") + 1, int.from_bytes(d[27:30], "little") + 1
    return None


def _tiff_size(d: bytes):
    e = "<" if d[:2] == b"II" else ">"
    try:
        off = struct.unpack(e + "I", d[4:8])[0]
        count = struct.unpack(e + "H", d[off:off + 2])[0]
        dims = {}
        for k in range(count):
            tag, typ = struct.unpack(e + "HH", d[off + 2 + 12 * k:off + 6 + 12 * k])
            if tag in (256, 257):  # ImageWidth, ImageLength (SHORT or LONG)
                raw = d[off + 10 + 12 * k:off + 14 + 12 * k]
                dims[tag] = struct.unpack(e + ("H" if typ == 3 else "I"), raw[:2] if typ == 3 else raw)[0]
        return dims[256], dims[257]
    except (struct.error, KeyError):
        return None


def _header_size(d: bytes):
    """(width, height) from the file header, or None if the format is unknown."""
    try:
        if d[:8] == b"\x89PNG\r\n\x1a\n":
            return _png_size(d)
        if d[:2] == b"\xff\xd8":
            return _jpeg_size(d)
        if d[:2] == b"BM":
            return _bmp_size(d)
        if d[:1] == b"P" and d[1:2] in b"123456" and len(d) > 2:
            return _pnm_size(d)
        if d[:4] == b"RIFF" and d[8:12] == b"WEBP":
            return _webp_size(d)
        if d[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff_size(d)
    except struct.error:
        return None
    return None


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` read from the header alone (PNG, JPEG, BMP, PNM, WebP, TIFF).

    Raises
    ------
    ImageReadError
        Missing file, or a header that none of those formats can read.
    """
    data = _read_bytes(path)
    if not data:
        raise ImageReadError("empty file", path)
    size = _header_size(data)
    if size is None:
        raise ImageReadError("cannot read the image size from the file header "
                             "(PNG, JPEG, BMP, PPM/PGM, WebP and TIFF are read)", path)
    return size


def _check_pixels(data: bytes, path, max_pixels: int | None) -> None:
    if max_pixels is None:
        return
    size = _header_size(data)
    if size is None:
        raise ImageReadError("cannot decode image: unknown or damaged header "
                             "(PNG, JPEG, BMP, PPM/PGM, WebP and TIFF are read)", path)
    w, h = size
    if w * h > max_pixels:
        raise ImageReadError(
            f"image is {w}x{h} = {w * h / 1e6:.1f} Mpx, over the limit of {max_pixels / 1e6:g} Mpx "
            f"(it would decode to at least {w * h * 3 / 2 ** 30:.2f} GiB); raise the pixel limit "
            f"(--max-pixels / max_pixels=) to read it", path)


def _decode(path: str | os.PathLike, flags: int = cv2.IMREAD_UNCHANGED, max_pixels: int | None = MAX_PIXELS) -> np.ndarray:
    data = _read_bytes(path)
    if not data:
        raise ImageReadError("empty file", path)
    # the header's size is checked before anything is decoded
    _check_pixels(data, path, max_pixels)
    # imdecode on bytes avoids cv2.imread's silent None and its non-ASCII path issues.
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None or img.size == 0:
        raise ImageReadError("cannot decode image", path)
    return img


def read_image(path: str | os.PathLike, max_pixels: int | None = MAX_PIXELS) -> np.ndarray:
    """Read an image as RGB.

    Gray images are tiled to 3 channels, alpha is dropped, 16-bit images are
    scaled to 0..255 (``round(v / 257)``). An image whose header declares more
    than ``max_pixels`` pixels is refused before decoding (None: no cap).

    Returns
    -------
    np.ndarray
        ``uint8 [H, W, 3]``, RGB order.

    Raises
    ------
    ImageReadError
        Missing, unreadable or undecodable file (message names the path).
    """
    img = _decode(path, max_pixels=max_pixels)
    if img.dtype == np.uint16:
        img = np.round(img.astype(np.float32) / 257.0).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ImageReadError(f"unsupported pixel type {img.dtype} (expected 8 or 16 bit)", path)
    if img.ndim == 2:
        img = img[:, :, None]
    c = img.shape[2]
    if c == 1:
        rgb = np.repeat(img, 3, axis=2)
    elif c == 2:
        # gray + alpha
        rgb = np.repeat(img[:, :, :1], 3, axis=2)
    elif c in (3, 4):
        rgb = img[:, :, 2::-1]  # cv2 decodes BGR(A); reverse the first three
    else:
        raise ImageReadError(f"unsupported channel count {c}", path)
    return np.ascontiguousarray(rgb)


def read_mask(path: str | os.PathLike, max_pixels: int | None = MAX_PIXELS) -> np.ndarray:
    """Read an 8/16-bit mask image.

    Returns
    -------
    np.ndarray
        ``[H, W]`` integer array as stored (first channel if the file has colour).
    """
    m = _decode(path, max_pixels=max_pixels)
    if m.ndim == 3:
        m = m[:, :, 0]
    return m


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write a PNG atomically.

    Parameters
    ----------
    image : np.ndarray
        ``uint8 [H, W, 3]`` RGB, ``[H, W, 4]`` RGBA, or ``uint8/uint16 [H, W]`` gray.
    """
    a = np.asarray(image)
    if a.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"write_png needs uint8 or uint16 data, got {a.dtype}")
    if a.ndim == 3 and a.shape[2] == 3:
        a = a[:, :, ::-1]
    elif a.ndim == 3 and a.shape[2] == 4:
        a = a[:, :, [2, 1, 0, 3]]
    elif a.ndim != 2:
        raise ValueError(f"write_png needs [H,W], [H,W,3] or [H,W,4], got shape {a.shape}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(a))
    if not ok:
        raise ValueError(f"PNG encoding failed ({path})")
    write_bytes(path, buf.tobytes())


# ---------------------------------------------------------------------------
# PFM


@contextlib.contextmanager
def _cv2_quiet():
    """OpenCV logs its own lines on stderr for a file it cannot decode; the caller
    raises one clear error instead."""
    old = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(old)


def read_pfm(path: str | os.PathLike) -> np.ndarray:
    """Read a PFM file with OpenCV (either byte order; rows in image order, top first).

    Values are divided by the magnitude of the header's scale, as OpenCV does (every
    dataset here writes +-1). Returns ``float32 [H, W]`` for ``Pf``, ``float32
    [H, W, 3]`` RGB for ``PF``.
    """
    data = _read_bytes(path)
    if data[:2] not in (b"Pf", b"PF") or not data[2:3].isspace():
        raise ImageReadError("not a PFM file (magic must be 'Pf' or 'PF')", path)
    try:
        with _cv2_quiet():
            a = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        a = None
    if a is None or a.size == 0:
        raise ImageReadError("cannot decode PFM (truncated data or malformed header)", path)
    # OpenCV returns colour as BGR; PFM stores RGB
    return a[:, :, ::-1].copy() if a.ndim == 3 else a


def write_pfm(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write ``float32 [H, W]`` or ``[H, W, 3]`` (RGB) as little-endian PFM (scale -1)."""
    a = np.asarray(array, dtype=np.float32)
    if a.ndim == 3 and a.shape[2] == 3:
        a = np.ascontiguousarray(a[:, :, ::-1])  # OpenCV takes BGR
    elif a.ndim != 2:
        raise ValueError(f"write_pfm needs [H,W] or [H,W,3], got shape {a.shape}")
    ok, buf = cv2.imencode(".pfm", a)
    if not ok:
        raise ValueError(f"OpenCV could not encode a PFM of shape {a.shape}")
    write_bytes(path, buf.tobytes())


# ---------------------------------------------------------------------------
# KITTI 16-bit PNG, npy


def read_kitti_png(path: str | os.PathLike, scale: float = 256.0,
                   max_pixels: int | None = MAX_PIXELS) -> tuple[np.ndarray, np.ndarray]:
    """Read a 16-bit disparity PNG (KITTI, DrivingStereo).

    An 8-bit file is refused: its values divided by ``scale`` would be scored as
    disparities below 1 px without any sign of the mistake.

    Returns
    -------
    disp : np.ndarray
        ``float32 [H, W]``, stored value / ``scale``.
    valid : np.ndarray
        ``float32 [H, W]``, 1 where ``disp > 0`` (0 is the "no GT" code).
    """
    raw = _decode(path, max_pixels=max_pixels)
    if raw.ndim != 2:
        raise ImageReadError(f"expected a single-channel disparity PNG, got {raw.shape[2]} channels", path)
    if raw.dtype == np.uint8:
        raise ImageReadError(
            f"an 8-bit PNG is not a disparity map: 16-bit PNG (value / {scale:g}) expected", path)
    if raw.dtype != np.uint16:
        raise ImageReadError(f"unsupported disparity PNG type {raw.dtype}", path)
    disp = raw.astype(np.float32) / np.float32(scale)
    valid = (disp > 0).astype(np.float32)
    return disp, valid


def write_kitti_png(
    path: str | os.PathLike, disp: np.ndarray, valid: np.ndarray | None = None, scale: float = 256.0
) -> None:
    """Write ``float [H, W]`` disparity as a 16-bit PNG, value ``round(d * scale)``.

    Finite values are clipped to ``[1, 65535]`` so a dense prediction never
    turns into the "invalid" code 0; non-finite pixels and pixels where
    ``valid < 0.5`` are written as 0.
    """
    d = np.asarray(disp, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"write_kitti_png needs [H,W], got shape {d.shape}")
    keep = np.isfinite(d)
    if valid is not None:
        keep &= np.asarray(valid) >= 0.5
    v = np.clip(np.round(np.where(keep, d, 0.0) * scale), 1, 65535)
    v = np.where(keep, v, 0).astype(np.uint16)
    write_png(path, v)


def write_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write an array as ``.npy`` atomically."""
    with atomic_write(path, "wb") as f:
        np.save(f, np.asarray(array), allow_pickle=False)


def read_disparity(path: str | os.PathLike, max_pixels: int | None = MAX_PIXELS) -> tuple[np.ndarray, np.ndarray]:
    """Read a disparity file by extension: ``.pfm``, 16-bit ``.png`` (/256) or ``.npy``.

    Returns
    -------
    disp, valid : np.ndarray
        ``float32 [H, W]`` each; valid is 1 where the value is finite (PFM,
        npy) or non-zero (PNG).
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".pfm":
        d = read_pfm(path)
        if d.ndim != 2:
            raise ImageReadError("expected a single-channel PFM", path)
        return d, np.isfinite(d).astype(np.float32)
    if suffix == ".png":
        return read_kitti_png(path, max_pixels=max_pixels)
    if suffix == ".npy":
        _read_bytes(path)  # uniform "not found" errors
        try:
            d = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise ImageReadError(f"cannot read npy: {e}", path) from None
        if not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)):
            raise ImageReadError(f"a disparity array must hold real numbers, got dtype {d.dtype}", path)
        d = np.squeeze(np.asarray(d, dtype=np.float32))
        if d.ndim != 2:
            raise ImageReadError(f"expected a 2-D disparity array, got shape {d.shape}", path)
        return d, np.isfinite(d).astype(np.float32)
    raise ImageReadError("unknown disparity format (use .pfm, .png or .npy)", path)


# ---------------------------------------------------------------------------
# pictures

# matplotlib's 'jet' breakpoints (x, value) per channel; 256-entry table below.
_JET_SEGMENTS = (
    ((0.0, 0.0), (0.35, 0.0), (0.66, 1.0), (0.89, 1.0), (1.0, 0.5)),
    ((0.0, 0.0), (0.125, 0.0), (0.375, 1.0), (0.64, 1.0), (0.91, 0.0), (1.0, 0.0)),
    ((0.0, 0.5), (0.11, 1.0), (0.34, 1.0), (0.65, 0.0), (1.0, 0.0)),
)


def _jet_lut() -> np.ndarray:
    x = np.linspace(0.0, 1.0, 256)
    chans = [np.interp(x, [p[0] for p in seg], [p[1] for p in seg]) for seg in _JET_SEGMENTS]
    # float -> byte by truncation, as an 8-bit RGBA export of the colormap does
    return (np.stack(chans, axis=1) * 255.0).astype(np.uint8)


_JET = _jet_lut()


def colorize(
    disp: np.ndarray,
    cmap: str = "jet",
    vmin: float | None = None,
    vmax: float | None = None,
    invalid: np.ndarray | None = None,
) -> np.ndarray:
    """Colour a disparity map.

    Parameters
    ----------
    disp : np.ndarray
        ``[H, W]`` disparity.
    cmap : {"jet", "turbo"}
        ``jet`` follows matplotlib's 256-colour table (the upstream demo);
        ``turbo`` uses OpenCV's table.
    vmin, vmax : float, optional
        Colour range; default the min/max of the finite, non-masked pixels.
    invalid : np.ndarray, optional
        ``bool [H, W]``; True pixels are painted black. Non-finite pixels are
        always black.

    Returns
    -------
    np.ndarray
        ``uint8 [H, W, 3]`` RGB.
    """
    d = np.asarray(disp, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"colorize needs [H,W], got shape {d.shape}")
    bad = ~np.isfinite(d)
    if invalid is not None:
        inv = np.asarray(invalid, dtype=bool)
        if inv.shape != d.shape:
            raise ValueError(f"invalid mask shape {inv.shape} != disparity shape {d.shape}")
        bad |= inv
    good = d[~bad]
    lo = float(vmin) if vmin is not None else (float(good.min()) if good.size else 0.0)
    hi = float(vmax) if vmax is not None else (float(good.max()) if good.size else 1.0)
    # an empty range maps everything to the bottom colour
    t = (d - lo) / (hi - lo) if hi > lo else np.zeros_like(d)
    t = np.clip(np.where(bad, 0.0, t), 0.0, 1.0)
    if cmap == "jet":
        idx = np.minimum((t * 256.0).astype(np.int64), 255)
        rgb = _JET[idx]
    elif cmap == "turbo":
        u8 = np.minimum((t * 256.0).astype(np.int64), 255).astype(np.uint8)
        rgb = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)[:, :, ::-1]
    else:
        raise ValueError(f"unknown colormap {cmap!r} (use 'jet' or 'turbo')")
    rgb = np.ascontiguousarray(rgb)
    rgb[bad] = 0
    return rgb


#: Colours of :func:`error_map` (RGB).
ERROR_COLORS = {
    "outlier": (255, 255, 255),  # |pred - gt| > threshold inside the mask (white, as upstream)
    "good": (0, 0, 0),  # within threshold (black, as upstream)
    "no_gt": (0, 0, 128),  # outside the evaluation mask (navy; upstream paints it black)
}


def error_map(
    pred: np.ndarray,
    gt: np.ndarray,
    valid: np.ndarray,
    threshold: float,
    max_disp: float | None = None,
) -> np.ndarray:
    """Bad-pixel picture.

    The mask is the evaluation's (``metrics.eval_mask``): ``valid >= 0.5``, finite
    ``gt`` and ``gt < max_disp`` (``max_disp`` None: no upper bound). Inside the mask a pixel
    is an outlier when ``|pred - gt| > threshold`` or the prediction is not
    finite. Colours are in :data:`ERROR_COLORS`: white outlier, black good,
    navy no ground truth.

    Parameters
    ----------
    pred, gt, valid : np.ndarray
        ``[H, W]`` each.

    Returns
    -------
    np.ndarray
        ``uint8 [H, W, 3]`` RGB.
    """
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    v = np.asarray(valid)
    if not (p.shape == g.shape == v.shape) or p.ndim != 2:
        raise ValueError(f"error_map needs equal [H,W] shapes, got {p.shape}, {g.shape}, {v.shape}")
    mask = eval_mask(g, v, max_disp)
    with np.errstate(invalid="ignore"):
        out = ~(np.abs(p - g) <= threshold)  # NaN/inf predictions count as outliers
    img = np.empty(p.shape + (3,), np.uint8)
    img[:] = ERROR_COLORS["no_gt"]
    img[mask & ~out] = ERROR_COLORS["good"]
    img[mask & out] = ERROR_COLORS["outlier"]
    return img
