"""The numpy reference renderer, the EXR/HDRI helpers and the image differences (no Blender needed)."""

from __future__ import annotations

import numpy as np
import pytest

from core.brdf import analytic
from core.render import hdri
from core.render import imagediff
from core.render import reference as render

SMALL = render.Camera(width=32, height=32)


def constant_env(value=1.0, height: int = 16) -> np.ndarray:
    return np.full((height, 2 * height, 3), value, dtype=np.float64)


def direction_env(height: int = 64) -> np.ndarray:
    """An environment whose colour encodes its direction: RGB = (1 + d) / 2."""
    return 0.5 + 0.5 * hdri.pixel_directions(height, 2 * height)


# ------------------------------------------------------------------------------------------------
# Equirectangular mapping


def test_mapping_matches_documented_cycles_convention():
    u, v = hdri.direction_to_uv(np.array([[1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]]))
    np.testing.assert_allclose(u[:3], [0.5, 0.25, 0.75])  # +x in the centre, azimuth grows to the left
    np.testing.assert_allclose(v[3:], [1.0, 0.0])  # v = 1 at the zenith (top row of the file)


def test_pixel_directions_round_trip_and_solid_angles():
    h, w = 8, 16
    u, v = hdri.direction_to_uv(hdri.pixel_directions(h, w))
    np.testing.assert_allclose(u * w - 0.5, np.broadcast_to(np.arange(w), (h, w)), atol=1e-9)
    np.testing.assert_allclose((1.0 - v) * h - 0.5, np.broadcast_to(np.arange(h)[:, None], (h, w)), atol=1e-9)
    assert hdri.solid_angles(h, w).sum() == pytest.approx(4 * np.pi)


def test_bilinear_lookup_reproduces_pixels_and_downsample_keeps_the_integral():
    rng = np.random.default_rng(0)
    env = rng.random((16, 32, 3))
    np.testing.assert_allclose(hdri.sample_bilinear(env, hdri.pixel_directions(16, 32)), env, atol=1e-12)
    small = hdri.downsample(env, 4)
    assert small.shape == (4, 8, 3)
    total = (env * hdri.solid_angles(16, 32)[..., None]).sum((0, 1))
    np.testing.assert_allclose((small * hdri.solid_angles(4, 8)[..., None]).sum((0, 1)), total)
    with pytest.raises(ValueError, match="divisor"):
        hdri.downsample(env, 3)


# ------------------------------------------------------------------------------------------------
# EXR input and output


def test_exr_round_trip_with_metadata(tmp_path):
    rng = np.random.default_rng(1)
    img = (rng.random((6, 10, 3)) * 100).astype(np.float32)
    path = tmp_path / "img.exr"
    hdri.write_exr(path, img, {"source": "test", "samples": 4})
    np.testing.assert_array_equal(hdri.read_exr(path), img)
    assert hdri.read_exr_metadata(path) == {"source": "test", "samples": "4"}
    hdri.write_exr(tmp_path / "half.exr", img, half=True)
    back = hdri.read_exr(tmp_path / "half.exr")
    assert back.dtype == np.float32
    np.testing.assert_allclose(back, img, rtol=1e-3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["half.exr", "img.exr"]  # no temporary left


def test_exr_errors_are_clear(tmp_path):
    import OpenEXR

    with pytest.raises(FileNotFoundError, match="no such EXR"):
        hdri.read_exr(tmp_path / "missing.exr")
    (tmp_path / "text.exr").write_text("not an image")
    with pytest.raises(ValueError, match="not an OpenEXR"):
        hdri.read_exr(tmp_path / "text.exr")
    grey = tmp_path / "grey.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Y": np.ones((4, 4), dtype=np.float32)}) as f:
        f.write(str(grey))
    with pytest.raises(ValueError, match="no R, G, B"):
        hdri.read_exr(grey)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        hdri.write_exr(tmp_path / "bad.exr", np.ones((4, 4)))


def test_bundled_hdris_are_readable_equirectangular_maps():
    paths = hdri.bundled_hdris()
    if not paths:
        pytest.skip("the bpy wheel (which ships the HDRIs) is not installed")
    assert "courtyard.exr" in {p.name for p in paths}
    env = hdri.read_exr(paths[0])
    assert env.dtype == np.float32 and env.shape == (512, 1024, 3) and env.min() >= 0.0


# ------------------------------------------------------------------------------------------------
# Renderer


def test_white_furnace_lambertian_sphere_renders_one():
    out = render.render(analytic.Lambertian(1.0), constant_env(1.0, 32), SMALL, lighting_height=32)
    assert out.image.dtype == np.float32 and out.image.shape == (32, 32, 3)
    sphere = out.image[out.mask]
    assert out.mask.sum() > 500
    np.testing.assert_allclose(sphere, 1.0, atol=2e-3)


def test_constant_environment_seen_through_the_camera():
    for camera in (SMALL, render.Camera(24, 16, projection="PERSP", fov=np.radians(70))):
        out = render.render(analytic.Lambertian(0.5), constant_env(0.7, 32), camera, lighting_height=32)
        np.testing.assert_allclose(out.image[~out.mask], 0.7, rtol=1e-6)
        np.testing.assert_allclose(out.image[out.mask], 0.35, atol=1e-3)
    dark = render.render(analytic.Lambertian(0.5), constant_env(0.7), SMALL, lighting_height=8, background=False)
    assert np.all(dark.image[~dark.mask] == 0.0)


def test_camera_geometry():
    origins, dirs = render.Camera(4, 2, ortho_scale=2.0).rays()
    np.testing.assert_allclose(dirs, np.broadcast_to([0.0, 1.0, 0.0], dirs.shape))
    # Row 0 is the top (+z), column 0 the left (-x); pixel centres sit half a pixel in.
    np.testing.assert_allclose(origins[0, 0], [-0.75, -4.0, 0.25])
    np.testing.assert_allclose(origins[1, 3], [0.75, -4.0, -0.25])
    fov = np.radians(60)
    _, dirs = render.Camera(2, 1, projection="PERSP", fov=fov, distance=3.0).rays()
    # Pixel centres at a quarter of the width: tan(angle) = tan(fov / 2) / 2.
    np.testing.assert_allclose(np.arctan2(dirs[0, 1, 0], dirs[0, 1, 1]), np.arctan(np.tan(fov / 2) / 2))
    with pytest.raises(ValueError):
        render.Camera(projection="FISHEYE")


def test_sphere_silhouette_and_normals():
    camera = render.Camera(64, 64, ortho_scale=2.0)
    mask, normals, _ = render.trace(camera)
    assert mask.sum() == pytest.approx(np.pi / 4 * 64 * 64, rel=0.01)
    np.testing.assert_allclose(np.linalg.norm(normals[mask], axis=1), 1.0)
    assert np.all(normals[mask][:, 1] < 0.0)  # every visible normal faces the camera (at -y)


def test_environment_quadrature_matches_directional_albedo():
    """Under a constant unit environment a pixel's radiance is the BRDF's directional albedo for its view."""
    lobe = analytic.Microfacet("ggx", 0.36, analytic.Constant(1.0))
    out = render.render(lobe, constant_env(1.0, 64), render.Camera(9, 9, ortho_scale=2.0), lighting_height=64)
    for r, c in ((4, 4), (2, 5), (6, 1)):
        n = out.normals[r, c]
        wo = np.array([0.0, -1.0, 0.0])  # towards the camera
        cos_o = float(n @ wo)
        expected = analytic.directional_albedo(lobe, [np.sqrt(max(1 - cos_o**2, 0.0)), 0.0, cos_o])
        np.testing.assert_allclose(out.image[r, c], expected, rtol=0.01)


def test_plane_sees_a_full_hemisphere_and_merl_tables_render():
    camera = render.Camera(20, 20, ortho_scale=2.2)
    out = render.render(analytic.Lambertian(1.0), constant_env(1.0, 32), camera, shape="plane",
                        plane_tilt=np.radians(40), lighting_height=32)
    assert 0 < out.mask.sum() < 400
    np.testing.assert_allclose(out.normals[out.mask][0], [0.0, -np.cos(np.radians(40)), np.sin(np.radians(40))])
    np.testing.assert_allclose(out.image[out.mask], 1.0, atol=3e-3)
    table = np.full((90, 90, 180, 3), 0.5 / np.pi)
    merl = render.render(render.merl_brdf(table), constant_env(1.0, 16), SMALL, lighting_height=16)
    np.testing.assert_allclose(merl.image[merl.mask], 0.5, atol=5e-3)


def test_mirror_ball_reflects_the_camera_direction_at_its_centre():
    env = direction_env(64)
    out = render.render_mirror(env, render.Camera(33, 33))
    centre = out.image[16, 16] * 2.0 - 1.0
    np.testing.assert_allclose(centre / np.linalg.norm(centre), [0.0, -1.0, 0.0], atol=1e-3)
    # Near the top the ball reflects the sky behind it: r = d - 2 (d.n) n with d = +y.
    n = out.normals[2, 16]
    top = out.image[2, 16] * 2.0 - 1.0
    np.testing.assert_allclose(top / np.linalg.norm(top), np.array([0.0, 1.0, 0.0]) - 2.0 * n[1] * n, atol=1e-3)
    assert top[2] > 0.5


# ------------------------------------------------------------------------------------------------
# Image differences


def test_ciede2000_identical_zero_shifted_positive():
    rng = np.random.default_rng(2)
    img = rng.random((12, 12, 3)) * 3.0
    mask = np.zeros((12, 12), dtype=bool)
    mask[2:10, 2:10] = True
    same = imagediff.ciede2000(img, img, mask)
    assert np.all(np.isnan(same[~mask]))
    assert imagediff.summary(same)["max"] == pytest.approx(0.0, abs=1e-9)
    shifted = imagediff.summary(imagediff.ciede2000(img, img * 1.1 + 0.02, mask))
    assert shifted["mean"] > 0.5 and shifted["n"] == 64
    assert set(shifted) == {"mean", "median", "p95", "max", "n"}
    # One exposure for both images: a global scale of both leaves the difference unchanged.
    np.testing.assert_allclose(
        imagediff.ciede2000(img, img * 1.1, mask)[mask], imagediff.ciede2000(7 * img, 7 * img * 1.1, mask)[mask]
    )


def test_erode_drops_the_rim():
    mask = np.zeros((7, 7), dtype=bool)
    mask[1:6, 1:6] = True
    assert imagediff.erode(mask, 1).sum() == 9
    assert imagediff.erode(mask, 3).sum() == 0


def test_error_map_and_contact_sheet(tmp_path):
    de = np.linspace(0, 6, 16).reshape(4, 4)
    de[0, 0] = np.nan
    coded = imagediff.error_map_image(de)
    assert coded.shape == (4, 4, 3) and coded.dtype == np.uint8
    assert tuple(coded[0, 0]) == (128, 128, 128)
    img = np.ones((4, 4, 3)) * 2.0
    path = tmp_path / "sheet.png"
    imagediff.contact_sheet([[img, img * 0.5, coded], [img, None]], [["a", "b", "dE"], "second"], path, title="t")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
