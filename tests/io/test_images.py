"""PNG, EXR and mp4 round trips, and clear errors for bad files."""

import imageio
import numpy as np
import pytest

from frugal_jax.io import read_exr, read_png, to_uint8, write_exr, write_png, write_video


def test_to_uint8_rounds_and_clips():
    x = np.array([-0.5, 0.0, 0.5 / 255, 1.49 / 255, 1.51 / 255, 0.5, 1.0, 2.0, np.nan])
    np.testing.assert_array_equal(to_uint8(x), [0, 0, 0, 1, 2, 128, 255, 255, 0])
    u = np.arange(256, dtype=np.uint8)
    assert to_uint8(u) is u


@pytest.mark.parametrize("channels", [None, 1, 3, 4])
def test_png_round_trip_is_8bit_exact(tmp_path, channels):
    rng = np.random.default_rng(0)
    shape = (7, 9) if channels is None else (7, 9, channels)
    img = rng.random(shape).astype(np.float32)
    write_png(tmp_path / "a.png", img)
    back = read_png(tmp_path / "a.png")
    assert back.dtype == np.float32
    assert back.shape == (7, 9, 1 if channels is None else channels)
    expected = np.round(img * 255) / 255
    np.testing.assert_allclose(back.reshape(expected.shape), expected, atol=1e-6)


def test_png_from_uint8(tmp_path):
    img = np.arange(5 * 6 * 3, dtype=np.uint8).reshape(5, 6, 3)
    write_png(tmp_path / "u.png", img)
    np.testing.assert_array_equal(np.round(read_png(tmp_path / "u.png") * 255).astype(np.uint8), img)


def test_png_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png at all")
    with pytest.raises(ValueError, match="bad.png"):
        read_png(bad)
    with pytest.raises(ValueError, match="missing.png"):
        read_png(tmp_path / "missing.png")
    with pytest.raises(ValueError, match="shape"):
        write_png(tmp_path / "x.png", np.zeros((4, 4, 2)))


@pytest.mark.parametrize("shape", [(6, 11), (6, 11, 1), (6, 11, 3), (6, 11, 4)])
def test_exr_round_trip_is_float32_exact(tmp_path, shape):
    rng = np.random.default_rng(1)
    arr = (rng.standard_normal(shape) * 100).astype(np.float32)
    arr.flat[0] = np.inf  # depth "missing" values survive
    write_exr(tmp_path / "d.exr", arr)
    back = read_exr(tmp_path / "d.exr")
    assert back.dtype == np.float32
    expected = arr[..., 0] if shape[-1:] == (1,) else arr
    np.testing.assert_array_equal(back, expected)


def test_exr_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"\x76\x2f\x31\x01garbage")
    with pytest.raises(ValueError, match="bad.exr"):
        read_exr(bad)
    with pytest.raises(ValueError, match="nothere.exr"):
        read_exr(tmp_path / "nothere.exr")
    with pytest.raises(ValueError, match="shape"):
        write_exr(tmp_path / "x.exr", np.zeros((2, 3, 4, 5)))


@pytest.mark.filterwarnings("ignore:os.fork")
def test_video_round_trip(tmp_path):
    # odd size: padded to even; flat grey frames survive H.264 almost exactly
    frames = np.stack([np.full((17, 23, 3), v) for v in np.linspace(0.1, 0.9, 6)])
    path = tmp_path / "v.mp4"
    write_video(path, frames, fps=12)
    with imageio.get_reader(path) as reader:
        back = np.stack([frame for frame in reader.iter_data()])
        fps = reader.get_meta_data()["fps"]
    assert back.shape == (6, 18, 24, 3)
    assert fps == pytest.approx(12)
    means = back.reshape(6, -1).mean(axis=1) / 255
    np.testing.assert_allclose(means, np.linspace(0.1, 0.9, 6), atol=0.02)
