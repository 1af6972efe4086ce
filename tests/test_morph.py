"""facegeo.apps.morph (the 3d morph, issue 16) and ``facegeo morph``."""

from __future__ import annotations

import numpy as np
import pytest

SIZE = 128


@pytest.fixture(scope="module")
def model():
    from facegeo.corpus import corpus_models

    return corpus_models()


@pytest.fixture(scope="module")
def scene():
    """An unseen identity, two expressions and poses, albedo on a textured background (no GL); the
    images' darkest value is 1, so a 0 in a morph frame is a pixel no source filled."""
    from facegeo.testing.morph_scenes import make_morph_scene

    sc = make_morph_scene(1001, SIZE, shading="albedo", backend="reference")
    return sc, np.maximum(sc.images, 1)


@pytest.fixture(scope="module")
def result(model, scene):
    from facegeo.apps.morph import morph

    models, faces, definition = model
    sc, (a, b) = scene
    return morph(a, b, *sc.landmarks, n=3, models=models, faces=faces, definition=definition, backend="reference")


def test_endpoints_shapes_and_no_holes(result, scene):
    _, (a, b) = scene
    res = result
    assert res.frames.shape == (5, SIZE, SIZE, 3) and res.frames.dtype == np.uint8
    np.testing.assert_array_equal(res.frames[0], a)
    np.testing.assert_array_equal(res.frames[-1], b)
    np.testing.assert_allclose(res.times, [0, 0.25, 0.5, 0.75, 1])
    assert res.method == "3d" and len(res.fits) == 2
    assert res.face_masks.shape == (5, SIZE, SIZE) and all(m.mean() > 0.05 for m in res.face_masks)
    assert not (res.frames == 0).all(axis=-1).any(), "a pixel left at the fill value (a hole)"
    # the intermediate frames are new images, not copies of an end
    for k in (1, 2, 3):
        assert np.abs(res.frames[k].astype(int) - a).mean() > 1 and np.abs(res.frames[k].astype(int) - b).mean() > 1
    assert {"fit", "maps", "join", "appearance"} <= set(res.seconds)


def test_sweeps_converge(result, model, scene):
    from facegeo.apps.morph import MAX_SWEEPS, SWEEP_TOLERANCE, morph

    ch = result.sweep_changes
    assert 1 <= len(ch) <= MAX_SWEEPS
    assert ch[-1] < SWEEP_TOLERANCE or len(ch) == MAX_SWEEPS
    assert all(x > y for x, y in zip(ch, ch[1:])), ch
    models, faces, definition = model
    sc, (a, b) = scene
    fixed = morph(a, b, *sc.landmarks, n=3, models=models, faces=faces, definition=definition, sweeps=4,
                  backend="reference")
    assert len(fixed.sweep_changes) == 4
    assert all(x > y for x, y in zip(fixed.sweep_changes, fixed.sweep_changes[1:])), fixed.sweep_changes
    np.testing.assert_allclose(fixed.sweep_changes[:len(ch)], ch, rtol=1e-6)   # the same sweeps, one more


def test_ablations(model, scene, result):
    from facegeo.apps.morph import morph

    models, faces, definition = model
    sc, (a, b) = scene
    kw = dict(n=3, models=models, faces=faces, definition=definition, backend="reference")
    none = morph(a, b, *sc.landmarks, appearance="none", **kw)
    assert none.sweep_changes == []
    temporal = morph(a, b, *sc.landmarks, appearance="temporal", sweeps=2, **kw)
    assert len(temporal.sweep_changes) == 2
    for r in (none, temporal):   # the same prewarp, a different appearance stage
        np.testing.assert_array_equal(r.face_masks, result.face_masks)
        assert 0.1 < np.abs(r.frames[2].astype(int) - result.frames[2]).mean() < 20


def test_different_people_fit_separately(model, scene, result):
    from facegeo.apps.morph import morph

    models, faces, definition = model
    sc, (a, b) = scene
    res = morph(a, b, *sc.landmarks, n=1, models=models, faces=faces, definition=definition, same_person=False,
                sweeps=1, backend="reference")
    np.testing.assert_array_equal(res.frames[[0, -1]], [a, b])
    # each photo fitted alone (model selection among the expression models), not the joint mixture
    assert all(f.model_name in models and f.coefficients.shape != (len(models),) for f in res.fits)
    assert result.fits[0].coefficients.shape == (len(models),)      # the joint fit's mixture weights


def test_images_of_different_sizes(model, scene):
    import cv2

    from facegeo.apps.morph import letterbox, morph

    models, faces, definition = model
    sc, (a, _) = scene
    b = cv2.resize(sc.images[1], (96, 160), interpolation=cv2.INTER_AREA)     # W 96, H 160
    lb = (sc.landmarks[1] + 0.5) * [96 / SIZE, 160 / SIZE] - 0.5
    res = morph(a, b, sc.landmarks[0], lb, n=2, models=models, faces=faces, definition=definition, sweeps=1,
                backend="reference")
    assert res.frames.shape == (4, SIZE, SIZE, 3)
    boxed, moved = letterbox(b, lb, (SIZE, SIZE))
    np.testing.assert_array_equal(res.frames[-1], boxed)
    # the landmarks follow the image: 96 x 160 -> 77 x 128, centred
    np.testing.assert_allclose(moved, (lb + 0.5) * [77 / 96, 0.8] - 0.5 + [(SIZE - 77) // 2, 0], atol=1e-9)


def test_letterbox_moves_landmarks_with_the_pixels():
    from facegeo.apps.morph import letterbox

    img = np.zeros((50, 100, 3), np.uint8)
    img[20:24, 60:64] = 255
    lm = np.tile([61.5, 21.5], (68, 1))
    out, moved = letterbox(img, lm, (200, 100))   # scale 1, 75 rows above and below
    assert out.shape == (200, 100, 3)
    x, y = moved[0]
    assert out[int(round(y)), int(round(x))].min() == 255 and (x, y) == (61.5, 96.5)


def test_interpolate_camera_takes_the_short_way():
    from facegeo.apps.morph import interpolate_camera, interpolate_times
    from facegeo.camera import WeakPerspective

    a = WeakPerspective(2.0, np.radians(170), 0.1, 0.0, 10, 20)
    b = WeakPerspective(3.0, np.radians(-170), -0.1, 0.2, 30, 40)
    mid = interpolate_camera(a, b, 0.5)
    assert np.isclose(abs(mid.yaw), np.pi) and np.isclose(mid.scale, 2.5) and np.isclose(mid.pitch, 0)
    assert (mid.tx, mid.ty, mid.roll) == (20.0, 30.0, 0.1)
    assert interpolate_camera(a, b, 0.0) == a
    np.testing.assert_allclose(interpolate_times(2), [0, 1 / 3, 2 / 3, 1])


def test_bad_arguments(scene):
    from facegeo.apps.morph import interpolate_times, morph
    from facegeo.errors import InputError, UnknownNameError

    sc, (a, b) = scene
    for n in (0, -2, 1.5, True):
        with pytest.raises(InputError, match="n:"):
            morph(a, b, *sc.landmarks, n=n)
    with pytest.raises(InputError, match="n:"):
        interpolate_times(0)
    with pytest.raises(UnknownNameError, match="known: 3d"):
        morph(a, b, *sc.landmarks, method="warp")
    with pytest.raises(UnknownNameError, match="appearance"):
        morph(a, b, *sc.landmarks, appearance="some")
    with pytest.raises(InputError, match="needs models"):
        morph(a, b, *sc.landmarks)
    with pytest.raises(InputError, match="sweeps"):
        morph(a, b, *sc.landmarks, sweeps=-1)


@pytest.mark.gl
def test_3d_middle_frame_beats_the_crossfade():
    """Shaded renders of an unseen identity 5-30 deg apart: the 3d method's middle frame against the
    render of the interpolated state, PSNR over the face, beats the registered cross-fade's."""
    from facegeo.apps.morph import interpolate_times, morph
    from facegeo.corpus import Corpus
    from facegeo.testing.morph_scenes import face_region, make_morph_scene, truth_frames

    c = Corpus.load()
    sc = make_morph_scene(1000, 192, faces=c.faces, definition=c.landmarks, noise=1.0, shading="shaded")
    truth = truth_frames(sc, interpolate_times(3))
    region = face_region(truth.masks[2])

    def psnr(frame):
        err = ((frame.astype(float) - truth.frames[2].astype(float))[region] ** 2).mean()
        return 10 * np.log10(255 ** 2 / err)

    kw = dict(n=3, models=c.expression_models(), faces=c.faces, definition=c.landmarks)
    ours = psnr(morph(*sc.images, *sc.landmarks, **kw).frames[2])
    fade = psnr(morph(*sc.images, *sc.landmarks, method="crossfade", n=3).frames[2])
    mesh = psnr(morph(*sc.images, *sc.landmarks, method="mesh", n=3).frames[2])
    assert ours > fade + 3 and ours > mesh + 1, (ours, fade, mesh)   # measured 31.2, 21.0, 24.1 dB


# ----------------------------------------------------------------------------- command line

@pytest.fixture(scope="module")
def pair(tmp_path_factory, scene):
    from facegeo.landmarks import write_landmarks
    from facegeo.viz import save_png

    import cv2

    sc, (a, b) = scene
    d = tmp_path_factory.mktemp("morph_pair")
    small = cv2.resize(b, (96, 112), interpolation=cv2.INTER_AREA)    # B of another size
    lb = (sc.landmarks[1] + 0.5) * [96 / SIZE, 112 / SIZE] - 0.5
    paths = {"a": save_png(d / "a.png", a), "b": save_png(d / "b.png", small),
             "la": write_landmarks(d / "a.pts", sc.landmarks[0]), "lb": write_landmarks(d / "b.pts", lb)}
    return d, paths


def _cli(*args):
    from facegeo.cli import main

    return main([str(x) for x in args])


def test_cli_writes_frames_at_a_size(pair, tmp_path):
    from facegeo.imageio import load_image

    d, p = pair
    out = tmp_path / "frames"
    assert _cli("morph", p["a"], p["b"], "-n", 2, "-o", out, "--landmarks-a", p["la"], "--landmarks-b", p["lb"],
                "--sweeps", 1) == 0
    files = sorted(out.iterdir())
    assert len(files) == 4
    assert all(load_image(f).shape == (SIZE, SIZE, 3) for f in files)
    np.testing.assert_array_equal(load_image(files[0]), load_image(p["a"]))


@pytest.mark.parametrize("n", [0, -3])
def test_cli_refuses_no_frames(pair, tmp_path, capsys, n):
    d, p = pair
    out = tmp_path / "m.gif"
    assert _cli("morph", p["a"], p["b"], "-n", n, "-o", out, "--landmarks-a", p["la"], "--landmarks-b", p["lb"]) == 2
    assert "-n" in capsys.readouterr().err and not out.exists()


def test_cli_refuses_an_input_as_output(pair, capsys):
    d, p = pair
    for out in (p["a"], p["la"]):
        before = out.read_bytes()
        assert _cli("morph", p["a"], p["b"], "-o", out, "--landmarks-a", p["la"],
                    "--landmarks-b", p["lb"]) == 2
        assert "one of the inputs" in capsys.readouterr().err
        assert out.read_bytes() == before


def test_cli_unwritable_output_fails_before_work(pair, tmp_path, capsys):
    d, p = pair
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert _cli("morph", p["a"], p["b"], "-o", blocker / "m.mp4", "--landmarks-a", p["la"], "--landmarks-b",
                p["lb"]) == 2
    err = capsys.readouterr().err
    assert str(blocker) in err and "morph prewarp" not in err


def test_cli_names_the_photo_without_a_face(pair, tmp_path, capsys):
    pytest.importorskip("dlib")
    from facegeo.viz import save_png

    d, p = pair
    blank = save_png(tmp_path / "blank.png", np.full((SIZE, SIZE, 3), 128, np.uint8))
    assert _cli("morph", p["a"], blank, "-o", tmp_path / "m.gif", "--landmarks-a", p["la"], "--no-retry") == 2
    err = capsys.readouterr().err
    assert "blank.png" in err and "no face" in err


def test_docstring_example_runs():
    import doctest

    from facegeo.apps import morph as module

    for name in ("morph",):
        tests = doctest.DocTestFinder(recurse=False).find(getattr(module, name), name, globs={})
        runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
        for t in tests:
            runner.run(t)
        result = runner.summarize(verbose=False)
        assert result.attempted and result.failed == 0


def test_outer_flow_follows_a_large_shift_of_the_whole_image():
    """The outer flow between A and B registers the pair by the fitted meshes' similarity first:
    a textured image moved 30 px (beyond one DIS pyramid level's reach at 128 px) comes back as
    that displacement, with a high forward-backward confidence away from the wrapped band."""
    from facegeo.apps.morph import _outer_flows
    from facegeo.render import rasterize
    from facegeo.testing.morph_scenes import background_texture

    shift = 30
    a = background_texture(SIZE, 7)
    b = np.roll(a, shift, axis=1)                       # B(x) = A(x - shift)
    faces = np.array([[0, 1, 2]])
    pa = np.array([[-50.0, -50.0, 0.0], [-40.0, -50.0, 0.0], [-50.0, -40.0, 0.0]])   # off the frame: no face pixels
    pb = pa + [shift, 0.0, 0.0]
    ra, rb = rasterize(pa, faces, (SIZE, SIZE), backend="reference"), rasterize(pb, faces, (SIZE, SIZE),
                                                                               backend="reference")
    (flow_ab, conf_b), (flow_ba, conf_a) = _outer_flows(a, b, pa, pb, ra, rb, faces, 40.0)
    inner = np.s_[16:-16, shift + 16:-16]               # on B's grid, away from the wrapped columns
    assert np.median(np.abs(flow_ab[inner][..., 0] + shift)) < 1.0
    assert np.median(np.abs(flow_ab[inner][..., 1])) < 1.0
    assert np.median(conf_b[inner]) > 0.8
    inner_a = np.s_[16:-16, 16:-16 - shift]
    assert np.median(np.abs(flow_ba[inner_a][..., 0] - shift)) < 1.0
    assert np.median(conf_a[inner_a]) > 0.8


def test_agreement_and_hardening_of_the_share():
    """Two prewarped sources that show different things (skin against a blue screen) do not agree;
    where they do not, A's share is pushed to 0 or 1 (no see-through mix), keeping 1/2 in the middle."""
    from facegeo.apps.morph import _agreement, _harden

    skin = np.full((20, 20, 3), (200, 150, 130), np.uint8)
    blue = np.full((20, 20, 3), (40, 100, 230), np.uint8)
    assert np.all(_agreement(skin, skin) == 1.0)
    assert np.all(_agreement(skin, blue) == 0.0)
    share = np.array([0.0, 0.3, 0.47, 0.5, 0.53, 0.7, 1.0])
    hard = _harden(share)
    assert hard[1] == 0.0 and hard[-2] == 1.0 and hard[3] == 0.5
    assert np.all(np.diff(hard) >= 0) and 0.0 < hard[2] < 0.5 < hard[4] < 1.0


def _textured(size=128, seed=3):
    import cv2

    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.uniform(0, 255, (size, size)).astype(np.float32), (0, 0), 1.5)
    grey = cv2.normalize(noise, None, 30, 220, cv2.NORM_MINMAX).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def test_alignment_flow_finds_a_shift_and_ignores_shading():
    """The alignment flow between two prewarped sources recovers a small shift between them, and
    reads a smooth change of brightness (another pose's shading) as no motion."""
    import cv2

    from facegeo.apps.morph import _alignment_flow
    from facegeo.imageops.warp import warp
    from facegeo.flow.fields import identity_map

    a = _textured()
    shift = np.array([2.5, -1.5], np.float32)
    b = warp(a, identity_map(a.shape[:2]) - shift, border="reflect")     # b(x + shift) = a(x)
    share = np.full((128, 128, 1), 0.5, np.float32)
    flow = _alignment_flow(a, b, share, 1, 10.0)
    inner = flow[24:-24, 24:-24].reshape(-1, 2)
    np.testing.assert_allclose(np.median(inner, axis=0), shift, atol=0.3)
    x = np.linspace(0.6, 1.3, 128, dtype=np.float32)[None, :, None]
    shaded = np.clip(a.astype(np.float32) * x, 0, 255).astype(np.uint8)   # same geometry, other lighting
    still = _alignment_flow(a, shaded, share, 1, 10.0)
    assert np.abs(still[24:-24, 24:-24]).mean() < 0.25
    # the gate: where moving the pair does not make it agree better (a patch only one source shows), no flow
    patch = a.copy()
    cv2.circle(patch, (64, 64), 20, (0, 0, 0), -1)
    gated = _alignment_flow(a, patch, share, 1, 10.0)
    assert np.hypot(*gated[50:78, 50:78].reshape(-1, 2).T).mean() < 0.35


def test_smooth_frontality_removes_a_speck(monkeypatch):
    """A speck of 0 (a fold of the fitted mesh flips a few normals) in an otherwise frontal grid:
    the smoothed frontality stays above its floor everywhere and near its neighbours' at the speck."""
    import facegeo.apps.morph as morph_module

    k = 7
    idx = np.arange(k * k).reshape(k, k)
    quads = np.c_[idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()]
    faces = np.r_[quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]
    centre = idx[3, 3]
    speck = np.ones(k * k)
    speck[centre] = 0.0
    monkeypatch.setattr(morph_module, "_frontality", lambda v, f: speck.copy())
    monkeypatch.setattr(morph_module, "FRONTALITY_FLOOR", 0.25)   # the weighting on (the default 1 turns it off)
    smooth = morph_module._smooth_frontality(np.zeros((k * k, 3)), faces)
    assert smooth.min() >= morph_module.FRONTALITY_FLOOR
    assert smooth[centre] > 0.6 and smooth[idx[0, 0]] > 0.95
    assert smooth[centre] < smooth[idx[0, 0]]            # still a little lower: smoothed, not erased


def test_end_corrections_find_what_the_meshes_missed():
    """Two photos whose fitted meshes say "same place" (identity maps) while B is A shifted: the
    correction on A's grid and on B's grid both recover the shift (where B shows what A shows), and
    it is 0 where the maps leave the face."""
    from facegeo.apps.morph import _end_corrections
    from facegeo.flow.fields import identity_map
    from facegeo.imageops.warp import OUTSIDE, warp

    a = _textured()
    shift = np.array([1.5, -1.0], np.float32)
    b = warp(a, identity_map(a.shape[:2]) - shift, border="reflect")     # b(x + shift) = a(x)
    same = identity_map(a.shape[:2])
    same[:, :16] = OUTSIDE                                               # off the face on the left
    corr_a, corr_b = _end_corrections(a, b, same, same, 10.0)
    for corr in (corr_a, corr_b):
        inner = corr[24:-24, 32:-24].reshape(-1, 2)
        np.testing.assert_allclose(np.median(inner, axis=0), shift, atol=0.3)
        assert np.all(corr[:, :16] == 0)


def test_agreement_grows_over_a_soft_outline(monkeypatch):
    """A blue screen that blends into skin over a few px (an outline in a prewarped source): with the
    growth, the blend and the pixels just beyond it count as disagreeing; without it they are partial."""
    import facegeo.apps.morph as morph_module

    skin = np.full((20, 40, 3), (200, 150, 130), np.float32)
    blue = np.full((20, 40, 3), (40, 100, 230), np.float32)
    ramp = np.clip((np.arange(40) - 18) / 4.0, 0, 1)[None, :, None]    # blue up to x=18, skin from x=22
    edge = np.rint(blue * (1 - ramp) + skin * ramp).astype(np.uint8)
    grown = morph_module._agreement(skin.astype(np.uint8), edge)
    monkeypatch.setattr(morph_module, "AGREEMENT_GROW", 0)
    plain = morph_module._agreement(skin.astype(np.uint8), edge)
    assert np.all(grown <= plain + 1e-6)
    assert plain[10, 21] > 0.05 and grown[10, 21] == 0.0
    assert grown[10, 35] == 1.0                                           # far into the skin they agree


def test_agreement_counts_a_change_of_colour_not_of_shading(monkeypatch):
    """Franck's dark grey collar against the skin of his neck (under 60 grey levels apart in every
    channel): on the face they differ in colour, so they mostly do not agree; the same skin in
    shadow agrees; off the face (or without the colour term) only the channels count."""
    import facegeo.apps.morph as morph_module

    skin = np.full((20, 20, 3), (131, 91, 73), np.uint8)
    collar = np.full((20, 20, 3), (79, 79, 76), np.uint8)
    shaded = np.rint(skin * 0.75).astype(np.uint8)
    face = np.ones((20, 20), np.float32)
    assert np.all(morph_module._agreement(skin, collar, face) < 0.25)
    assert np.all(morph_module._agreement(skin, shaded, face) == 1.0)
    assert np.all(morph_module._agreement(skin, collar) == 1.0)
    assert np.all(morph_module._agreement(skin, collar, 0 * face) == 1.0)
    monkeypatch.setattr(morph_module, "AGREEMENT_CHROMA", 0.0)
    assert np.all(morph_module._agreement(skin, collar, face) == 1.0)


def test_moving_boxes_cover_every_moving_pixel():
    """The boxes of the sweep's composition hold every pixel where the upsampled flow is not 0,
    and leave out most of an image whose flow moves only a patch."""
    from facegeo.apps.morph import _moving_boxes, _upsample

    rng = np.random.default_rng(3)
    for shrink, size in ((2, (256, 256)), (2, (251, 199)), (1, (90, 130))):
        h, w = -(-size[0] // shrink), -(-size[1] // shrink)
        flow = np.zeros((h, w, 2), np.float32)
        flow[h // 3:h // 3 + 7, w // 2:w // 2 + 5] = rng.normal(0, 1, (7, 5, 2))
        flow[h - 1, 0] = 0.5                                  # a corner too
        full = _upsample(flow, shrink, size)
        inside = np.zeros(size, bool)
        for box in _moving_boxes(flow, shrink, size):
            inside[box] = True
        assert np.all(inside[np.any(full != 0, axis=2)])
        assert inside.mean() < 0.25


def test_refine_features_aligns_a_shifted_eye_inside_its_box_only():
    """Two sources that show a small dark blob (an iris) 2 px apart inside a feature box: after the
    refinement they agree there (the frame shows one blob, not two), and outside the box nothing
    changed."""
    import cv2

    from facegeo.apps.morph import _mix, _refine_features
    from facegeo.flow.fields import identity_map

    a = _textured()
    b = a.copy()
    cv2.circle(a, (60, 64), 6, (20, 20, 20), -1)
    cv2.circle(b, (62, 64), 6, (20, 20, 20), -1)
    grid = identity_map(a.shape[:2])
    share = np.full((128, 128, 1), 0.5, np.float32)
    images = [(a.copy(), b.copy())]
    maps = [(grid.copy(), grid.copy())]
    frames = [_mix(a, b, share)]
    box = np.s_[34:94, 28:96]
    blob = np.s_[54:75, 49:74]
    before = cv2.absdiff(images[0][0], images[0][1])[blob].mean()
    out = _refine_features((a, b), images, maps, [share], frames, np.array([0.5]), [(box, 8.0)], 10.0)
    (ra, rb), = images
    after = cv2.absdiff(ra, rb)[blob].mean()
    assert after < 0.5 * before
    outside = np.ones((128, 128), bool)
    outside[box] = False
    np.testing.assert_array_equal(out[0][outside], _mix(a, b, share)[outside])


def test_end_corrections_skip_a_mouth_that_opens(monkeypatch, model, scene, result):
    """Scene 1001 is neutral -> surprise: the fitted lips' inner gap changes by more than
    ENDS_MOUTH_OPENING, so the end corrections are 0 on each end's mouth (they are not when the
    threshold is raised) and unchanged away from it."""
    import cv2

    import facegeo.apps.morph as m
    from facegeo.flow.expression import map_method

    models, faces, definition = model
    sc, (a, b) = scene
    fit_a, fit_b = result.fits
    lm = np.asarray(fit_a.landmark_vertices)
    gaps = [m._mouth_opening(f.vertices_image[lm, :2]) for f in (fit_a, fit_b)]
    assert abs(gaps[0] - gaps[1]) > m.ENDS_MOUTH_OPENING

    def ends():
        run = m._Morph3D(a, b, fit_a, fit_b, np.asarray(faces, np.int64), result.times, "reference", False,
                         m._Clock())
        return run._ends(m.RESIDUAL_LIMIT * SIZE, map_method("reference"))

    skipped = ends()
    monkeypatch.setattr(m, "ENDS_MOUTH_OPENING", 1.0)
    kept = ends()
    assert skipped[2] == kept[2]
    for k, fit in enumerate((fit_a, fit_b)):
        mouth = np.zeros((SIZE, SIZE), np.uint8)
        cv2.fillConvexPoly(mouth, cv2.convexHull(np.rint(fit.vertices_image[lm[48:68], :2]).astype(np.int32)), 1)
        mouth = mouth > 0
        assert np.abs(kept[k][mouth]).max() > 0.01   # something there to skip (128 px: small)
        inner = cv2.erode(mouth.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0   # the taper ends at the grown hull
        assert np.abs(skipped[k][inner]).max() < 1e-6
        far = np.ones((SIZE, SIZE), np.uint8)
        far[cv2.dilate(mouth.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0] = 0
        np.testing.assert_array_equal(skipped[k][far > 0], kept[k][far > 0])
