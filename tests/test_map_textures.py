"""The shot's per-frame PNG textures: zlib's RLE strategy with the Average row filter, the same pixels."""

import struct
import zlib

import numpy as np

from usdexpr.io.images import read_image, write_image
from usdexpr.io.shot import TEXTURE_PNG_COMPRESSION, ShotWriter


def _png_rows_filters(data, width, channels=3):
    """The filter type byte of every row of an 8-bit PNG (bytes)."""
    pos, idat = 8, b""
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if kind == b"IDAT":
            idat += data[pos + 8:pos + 8 + n]
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride = 1 + width * channels
    return raw[::stride][: len(raw) // stride]


def test_frame_textures_are_rle_avg_pngs_of_the_same_pixels(tmp_path):
    assert TEXTURE_PNG_COMPRESSION == "rle-avg"
    rng = np.random.default_rng(0)
    h, w = 48, 40
    yy, xx = np.mgrid[0:h, 0:w] / 40.0
    image = np.clip(np.stack([xx, yy, xx * yy], -1) + 0.02 * rng.random((h, w, 3)), 0, 1).astype(np.float32)
    shot = ShotWriter(tmp_path / "shot.usda", (w, h), 24.0, (1, 1), ["face"], ["neutral"])
    shot.write_frame(1, image, np.zeros((3, 2)), {"face": np.array([1.0])}, (1.0, 0.0, 0.0, 0.0))
    shot.close()
    (tex,) = shot.written
    write_image(tmp_path / "avg.png", image, compression="rle-avg")
    write_image(tmp_path / "adaptive.png", image)
    data = tex.read_bytes()
    assert data == (tmp_path / "avg.png").read_bytes()              # a card's texture is the image itself
    assert set(_png_rows_filters(data, w)) == {3}                  # every row filtered Average
    assert len(set(_png_rows_filters((tmp_path / "adaptive.png").read_bytes(), w))) > 1
    assert np.array_equal(read_image(tex), read_image(tmp_path / "adaptive.png"))
    assert np.array_equal(read_image(tex, dtype=np.uint8), np.rint(image * 255).astype(np.uint8))
