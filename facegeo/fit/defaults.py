"""The fits' tuned priors and landmark weights, per fit and per model family: the one place they live.

Every fit function of :mod:`facegeo.fit` leaves these parameters at a "tuned" default and reads
them here when called (:func:`resolve`): a numeric prior left at ``None``, and a ``weights``,
``prior_style`` or ``candidates`` left at :data:`TUNED` (for these ``None`` already means
something: the thesis's weights, the mixture without a style offset, every expression pair). The render test
``render_tests/test_fit_ground_truth.py``, the benchmarks and the command line read the same
table, and ``benchmarks/eval_fit.py`` prints how what it chooses differs from what is stored.

Fits (keys of :data:`DEFAULTS` per family):

- ``"single"``: :func:`facegeo.fit.fit_single` (thesis Algorithm 6, model selection);
- ``"joint"``: :func:`facegeo.fit.fit_joint` (Algorithm 7, shared identity, every pair);
- ``"tensor"``: :func:`facegeo.fit.fit_tensor` / :func:`facegeo.fit.fit_joint_tensor`;
- ``"mixture"``: :func:`facegeo.fit.fit_joint_mixture`;
- ``"pruned"``: :func:`facegeo.fit.joint_fit_pruned` (Algorithm 7 over the pairs of each photo's
  best single fits): never tuned by itself; its single fits use the ``"single"`` values, its
  pair fits the ``"joint"`` ones, and it holds the number of candidates per photo;
- ``"video_tensor"``, ``"video_mixture"``: :func:`facegeo.fit.fit_video` of each kind (its default
  kind per family in :data:`VIDEO_KIND`), chosen by ``benchmarks/eval_video_fit.py --tune``.

Families: ``"corpus"``, the values ``python benchmarks/eval_fit.py`` chose on its validation
scenes (seeds 3000-3015, both kinds, 1 px landmark noise; models of the committed synthetic
corpus); ``"sfm"``, the values ``python benchmarks/eval_fit.py --model sfm`` chose on SFM validation
scenes (:mod:`facegeo.testing.sfm_scenes`, issue 13). Every prior is dimensionless and applies to
coefficients in standard deviations of the model (:mod:`facegeo.fit._solver` derives the units),
so values of one family are a meaningful start for another model.
"""

from __future__ import annotations

import copy

import numpy as np

from ..errors import InputError, UnknownNameError
from ..landmarks.definition import MOUTH2_WEIGHTS, UNIFORM_WEIGHTS

__all__ = ["TUNED", "NONE_IS_A_VALUE", "JAW_HALF_WEIGHTS", "REAL_FACE_NEUTRAL_MARGIN", "FITS", "FAMILIES", "DEFAULTS",
           "VIDEO_KIND", "CONTOUR", "SFM_BLEND_SD", "JAW_MODES", "SELECTION_FULL_FITS", "SELECTION_RANKING_COMPONENTS", "SELECTION_RTOL", "fit_defaults", "resolve", "resolve_selection"]


class _Tuned:
    """Marker of a parameter left to :mod:`facegeo.fit.defaults` where ``None`` means something else."""

    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "TUNED"

    def __reduce__(self):
        return (_Tuned, ())


TUNED = _Tuned()
"""Default of ``weights`` and ``prior_style``: the value of :data:`DEFAULTS` for the fit and family."""

NONE_IS_A_VALUE = ("weights", "prior_style", "candidates")
"""Parameters for which ``None`` is a value (thesis weights, no style offset, every pair), so their default is TUNED."""

FITS = ("single", "joint", "tensor", "mixture", "pruned", "video_tensor", "video_mixture")

# fit_video (issue 15): "video_tensor" / "video_mixture" the four weights of each kind (dimensionless, as
# above; the identity prior counts once per frame with landmarks); VIDEO_KIND the kind of kind="auto".
# The expression prior and weights are the one-photo fits'; the identity prior (0.1, 0.3, 1 x the
# one-photo value) and the smoothness (smooth 5e-4 / 5e-3 / 5e-2 x smooth2 0 / 0.5, and the values below
# as first stored) chosen by `python benchmarks/eval_video_fit.py --tune --frames 60 --validation 1
# --test 0 --jobs 2` on validation clips (seeds 3000, smile and mixed, 1 px + 2 % outliers): the least
# mesh + expression error among the settings of jitter <= 2 x the truth's. Only the corpus tensor moved
# (mesh / expr / jitter 1.052 / 0.538 / 0.021 -> 1.028 / 0.516 / 0.014 mm); its smooth and smooth2
# and the SFM mixture's identity prior sit at the edge of that grid. "prior_bound" (the mixture kind's
# weights outside the convex range, session 10) by `python benchmarks/eval_video_fit.py --bound 0 1e-5
# 1e-4 1e-3 1e-2 --test 0 --validation 2 --frames 80 --jobs 2`: on the validation clips mesh / expr
# corpus 1.7605 / 0.4462 -> 1.7593 / 0.4359 mm, SFM 2.8838 / 0.6440 -> 2.8888 / 0.5990 at 1e-4; larger
# values lower expr further (1e-2: 0.359 / 0.494) but raise mesh (+1 % / +7 %) and the landmark rms on
# the real franck tracks (2.20 -> 2.26 px at 1e-4, 2.66 at 1e-3, 2.98 at 1e-2); with 1e-4 the fit of
# cap12_edit 0-999 converges (4 iterations; 30 unconverged without the bound).
_VIDEO_CORPUS = {
    "video_tensor": {"prior_identity": 1.57e-6, "prior_expression": 5.23e-6, "smooth": 5e-4, "smooth2": 0.5,
                     "weights": MOUTH2_WEIGHTS},
    "video_mixture": {"prior_identity": 2.02e-6, "prior_expression": 6.75e-7, "smooth": 5e-3, "smooth2": 5e-2,
                      "weights": UNIFORM_WEIGHTS, "prior_bound": 1e-4},
}

# Every prior is dimensionless (issue 13): a weight on coefficients in standard deviations of the
# model against the weighted mean squared landmark residual in units of the face's landmark radius
# (facegeo.fit._solver derives it; the solver multiplies it by S = prior_scale(...) = W L^2, mm^2).
# The corpus values are the earlier mm^2 values (chosen by eval_fit.py on the corpus's validation
# scenes: single 8, joint 0.02, tensor 1 / 1, mixture 0.3 / 0.1 / 0.3 / 3) divided by the corpus
# models' S (191838 with the mouth at 2, 148239 uniform; the corpus tensor's 191130), to 3 digits.
_CORPUS = {
    # uniform weights with the mouth at 2
    "single": {"prior": 4.17e-5, "weights": MOUTH2_WEIGHTS},
    # prior on the shared identity's coefficients in each expression model; all landmarks weight 1
    "joint": {"prior": 1.35e-7, "weights": UNIFORM_WEIGHTS},
    # weights of |(gamma - mean) / sd|^2 and |(beta - mean) / sd|^2
    "tensor": {"prior_identity": 5.23e-6, "prior_expression": 5.23e-6, "weights": MOUTH2_WEIGHTS},
    # identity, mixture-weight and style priors and the L1 weight on the mixture weights
    "mixture": {"prior": 2.02e-6, "prior_mixture": 6.75e-7, "prior_style": 2.02e-6, "sparsity": 2.02e-5,
                "weights": UNIFORM_WEIGHTS},
    # candidate expression models per photo (None: every pair, i.e. fit_joint itself)
    "pruned": {"candidates": 3},
    **_VIDEO_CORPUS,
}

JAW_HALF_WEIGHTS = {**UNIFORM_WEIGHTS, "jaw": 0.5}
"""Uniform weights with the jaw at 0.5: the SFM family's choice (its silhouette landmarks sit off the
model's contour vertices at large yaw, see :mod:`facegeo.testing.sfm_scenes`)."""

# Chosen by `python benchmarks/eval_fit.py --model sfm --validation 6 --test 20 --noise 1 --jobs 2
# --methods single tensor mixture --weights uniform uniform-jaw0.5 --fix prior_style=none` on SFM
# validation scenes (seeds 3000-3005, both kinds, 1 px; the CLI's models of 64 sampled identities).
# prior_style none: the SFM's blendshapes are the same for every identity, so a style offset has
# nothing to fit. "joint" (Algorithm 7, 49 pairs per fit) by `... --model sfm --validation 6 --test 20
# --noise 1 --jobs 2 --methods single joint --weights uniform` (its validation curve is flat and noisy:
# 0.41-0.59 over the grid).
_VIDEO_SFM = {
    "video_tensor": {"prior_identity": 5.21e-6, "prior_expression": 5.21e-6, "smooth": 5e-3, "smooth2": 5e-2,
                     "weights": JAW_HALF_WEIGHTS},
    "video_mixture": {"prior_identity": 5.21e-7, "prior_expression": 6.75e-7, "smooth": 5e-3, "smooth2": 5e-2,
                      "weights": JAW_HALF_WEIGHTS, "prior_bound": 1e-4},
}
_SFM = {
    "single": {"prior": 6.67e-4, "weights": JAW_HALF_WEIGHTS},
    "joint": {"prior": 1.04e-7, "weights": UNIFORM_WEIGHTS},
    "tensor": {"prior_identity": 5.21e-6, "prior_expression": 5.21e-6, "weights": JAW_HALF_WEIGHTS},
    "mixture": {"prior": 5.21e-7, "prior_mixture": 6.75e-7, "prior_style": None, "sparsity": 0.0,
                "weights": JAW_HALF_WEIGHTS},
    "pruned": {"candidates": 3},
    **_VIDEO_SFM,
}

REAL_FACE_NEUTRAL_MARGIN = 4.24e-3
"""``neutral_margin`` (landmark radii) of :func:`facegeo.fit.fit_single` that ``facegeo fit`` uses with
the corpus models on real photos (:func:`facegeo.fit.single.select_model`): ``python
benchmarks/eval_model_selection.py`` chose it on the validation half of hand-labelled neutral /
smiling franck.webm frames (``benchmarks/data/franck_expression_labels.json``; best accuracy for
4.0e-3 to 4.5e-3). Not the corpus family's default: on the rendered ground truth
(``render_tests/test_fit_ground_truth.py``) it moves the single fits' flow error on pure
expressions from 0.308 to 0.393 of the true flow at 1 px (mixed: 0.642 -> 0.617)."""

DEFAULTS = {
    "corpus": _CORPUS,
    # SFM (Surrey Face Model shape model with blendshapes, facegeo.models.sfm)
    "sfm": _SFM,
}
"""family -> fit -> parameter -> tuned value (a copy is what :func:`fit_defaults` hands out)."""

FAMILIES = tuple(DEFAULTS)

VIDEO_KIND = {"corpus": "mixture", "sfm": "tensor"}
"""family -> the kind :func:`facegeo.fit.fit_video` uses with ``kind="auto"`` and per-expression models:
the one of lower mesh error on the validation clips of ``benchmarks/eval_video_fit.py --tune`` (corpus
mixture 0.936 mm against tensor 1.028; SFM tensor 1.995 against mixture 3.018)."""


CONTOUR = {"corpus": "silhouette", "sfm": "closest"}
"""family -> the jaw rule (:mod:`facegeo.fit.contour`) for real faces: :func:`facegeo.fit.fit_single` with
``contour=None``, and ``facegeo fit`` without ``--contour``. Not the library's default (``"closest"``,
like :data:`REAL_FACE_NEUTRAL_MARGIN` not being the neutral margin's): on the rendered test scenes of
``benchmarks/eval_fit.py`` the silhouette rule improves the single fits' pose and mesh error but
costs 2-16 % of their flow error (docs/evaluations.md).

Corpus: ``"silhouette"`` (issue 13). With ``"closest"`` a jaw landmark on a face narrower than the
model takes an inner cheek vertex and nothing pulls the model's outline in: on 40 franck frames
with detected landmarks (validation, ``python benchmarks/eval_real_photos.py --validate 40``) the
mean distance of the jaw points to the fitted silhouette was 0.153 eye-corner distances with
"closest", 0.030 with "hull", 0.038 with "outward" and 0.028 with "silhouette"; on the corpus
validation scenes (seeds 3000-3005, 1 px) the single fits' pose error went from 0.88 to 0.67 deg
and their flow error from 0.369 to 0.307 of the true flow ("hull": 1.45 deg, 0.811). The rule
carries its jaw residual (:data:`facegeo.fit.contour.JAW_RESIDUAL`): since session 9 the
point-to-outline residual at weight 4, which took the franck validation frames from 0.028 to 0.019,
and since session 10 its outline strip (:data:`facegeo.fit.contour.OUTLINE_FRACTIONS`: paths between the
17 jaw paths, so the lower jaw corners carry contour candidates), which took 40 franck and 40 cap12 frames
from 0.0191 / 0.0229 to 0.0181 / 0.0144 (eos 0.0204 / 0.0166).
Test figures (photos, rendered truth) in docs/evaluations.md.
SFM: ``"closest"``, the library default (the rendered SFM scenes of ``benchmarks/eval_fit.py --model sfm``
and the joint fits use it too). Session 11 measured ``"silhouette"`` for real faces and did not take it.
Leave-one-group-out error (``python benchmarks/eval_real_photos.py --validate 30 --validate-fitters sfm eos
--sfm-prior-factor 1 0.3 0.1 --sfm-contour closest silhouette``, 30 franck and 30 cap12 frames, mean of
brows / eyes / nose / mouth / jaw, eye-corner distances): "closest" 0.0559, "silhouette" 0.0545 (lower on
both videos; brows 0.0455 -> 0.0397, mouth 0.0764 -> 0.0735, nose 0.0581 -> 0.0600), eos 0.0499; prior
x0.3 / x0.1 / x3 0.0562 / 0.0581 / 0.0564 ("closest"), 0.0556 / 0.0587 / 0.0541 ("silhouette"). On the SFM
rendered validation scenes (seeds 3000-3005, 1 px, single fits) it lowers the median pose error from 2.64
to 1.69 deg but raises the flow error (pure 0.194 -> 0.221, mixed 0.833 -> 0.858 of the true flow). On the 6
test photos (``python benchmarks/eval_real_photos.py``, scored once) held-out 0.0396 -> 0.0395 (eos 0.0393),
jaw silhouette 0.0295 -> 0.0261 (eos 0.0153), and it costs 3x the CPU:
``python benchmarks/bench_eos.py --facegeo-model expressions`` 15 -> 45-50 ms per fit (eos 103-106 ms),
inner RMS 5.09 -> 5.10 px."""


SFM_BLEND_SD = 1.0
"""The model of ``facegeo fit --model sfm`` on one photo: the SFM shape model with its 6 blendshapes as
continuous coefficients (:func:`facegeo.models.sfm.blendshape_model`, prior SD ``SFM_BLEND_SD`` whole
blendshapes), as eos fits it (unconstrained; eos: non-negative), instead of a selection among the
per-expression models (``None``: that selection, :data:`SELECTION_FULL_FITS`). The joint fits (``fit --joint``,
``transfer``) keep the per-expression models, which their mixtures need.

Chosen in session 11 on validation frames (``python benchmarks/eval_real_photos.py --validate 30
--validate-fitters sfm eos --sfm-model discrete blend:0.5 blend:1 blend:2 blend:4``, 30 franck + 30 cap12
frames, dlib's points; leave-one-group-out mean, eye-corner distances): discrete selection 0.0559, blend SD
0.5 / 1 / 2 / 4: 0.0483 / 0.0483 / 0.0497 / 0.0520, eos 0.0499 (with the family's prior; x0.3 / x3 at SD 1:
0.0503 / 0.0480; non-negative coefficients by an active set: 0.0492). Per group at SD 1 (brows / eyes / nose /
mouth / jaw): 0.0406 / 0.0366 / 0.0510 / 0.0591 / 0.0541 (eos 0.0497 / 0.0395 / 0.0414 / 0.0607 / 0.0583).
On the SFM rendered validation scenes (seeds 3000-3015, both kinds, 1 px, single fits) median pose 2.47 ->
2.27 deg, flow error of mixed expressions 0.840 -> 0.405 of the true flow, of pure ones (exactly one whole
blendshape, which the discrete selection matches exactly) 0.152 -> 0.328. Test figures in docs/evaluations.md."""


JAW_MODES = {"corpus": (3, 15.0, False), "sfm": None}
"""family -> ``(count, sd)``, ``(count, sd, orthogonal)`` or None: the lower-face shape modes
(:mod:`facegeo.fit.jaw_modes`: the first ``count`` of jaw-corner width per side, corner height, chin height,
chin width; standard deviation ``sd`` mm; orthogonalised against the identity basis unless ``orthogonal``
is False) appended to the chosen model's identity columns in :func:`facegeo.fit.fit_single`'s fit with the
``"silhouette"`` rule (what ``facegeo fit --model corpus`` runs); None: none. Other rules (the library
default ``"closest"``, transfer's fits) and the other fits never use them.

Corpus ``(3, 15.0, False)``: the two jaw-corner widths and the corner height, 15 mm, not orthogonalised
(orthogonalised modes move the whole face and cost held-out error), chosen by ``python
benchmarks/eval_real_photos.py --validate 40 --rules ...`` on 40 franck and 40 cap12 frames (the least
jaw distance among the settings whose held-out error is not above the one without): jaw 0.0162 ->
0.0123 eye-corner distances, held-out 0.0792 -> 0.0769 (eos 0.0185). Test figures and the whole grid in
docs/evaluations.md ("lower-face shape modes")."""


SELECTION_FULL_FITS = {"corpus": None, "sfm": 2}
"""family -> ``full_fits`` of :func:`facegeo.fit.fit_single`'s model selection (``method="lm"``): how
many of the models are fitted fully; ``None``: every model, each from scratch. With ``k``: one shared
ranking fit (the first model's mean and :data:`SELECTION_RANKING_COMPONENTS` leading components plus
one column per other model's mean difference), every model ranked by the landmark RMS of its
closed-form coefficients at that fit's camera and jaw correspondences
(:func:`facegeo.fit.single.rank_models`), and the ``k`` best fitted fully from that fit's camera and
jaw; the choice is made among those. SFM 2 (what ``facegeo fit --model sfm`` runs), chosen by
``python benchmarks/eval_fast_selection.py --franck 62`` on validation data: with 2 it chose the
full selection's model on 0.938 of 64 photos of the scenes (seeds 3000-3015, both kinds, 1 px) and
0.935 of 62 franck frames with detected landmarks (1: 0.844 / 0.726; 3: 0.938 / 0.952), and its
single fits' errors are about those of fitting every model (pure / mixed: mean pose 2.63 / 2.49 deg
against 2.71 / 2.54, mesh 3.65 / 3.81 mm against 3.65 / 3.87, flow 0.152 / 0.840 of the true flow
against 0.237 / 0.837) at about 0.3 of the CPU time (10.1 against 35.6 ms at load 16).
Corpus ``None``: its models do not share a basis, ``facegeo fit`` keeps neutral by a margin on the
full fits' RMS (:data:`REAL_FACE_NEUTRAL_MARGIN`) and ranks with another jaw rule than it fits the
chosen model with (:data:`facegeo.fit.single.SELECTION_CONTOUR`); not evaluated with the fast path."""


SELECTION_RANKING_COMPONENTS = 10
"""Identity components of the shared ranking fit of a fast model selection (:data:`SELECTION_FULL_FITS`):
the first model's leading components beside one column per other model (its mean difference).
``python benchmarks/eval_fast_selection.py`` on the SFM validation scenes: 10 components
gave the same mesh and flow errors as all 63 and the same median pose error (mean pose error on pure
expressions 2.63 against 2.56 deg), 0 slightly worse on mixed expressions (pose median 2.50 against
2.36 deg, flow 0.851 against 0.840); fewer columns make the ranking fit cheaper (per selection, at
load 16: 10.1 ms with 10, 11.6 with all)."""


SELECTION_RTOL = 1e-4
"""Relative cost tolerance of the Levenberg-Marquardt solves of a fast model selection (the ranking fit and
the full fits, :data:`SELECTION_FULL_FITS`; :func:`facegeo.fit._solver.lm_solve`'s ``rtol``, 1e-6 elsewhere):
a solve stops when a step lowers the cost by less than this fraction. The last step of a solve at 1e-6
typically lowered the cost by 1e-7 to 1e-9 of itself (parameter steps of 1e-4 to 3e-3); 1e-4 saves about a
quarter of the LM iterations of ``facegeo fit --model sfm`` (16.0 -> 12.1 per selection on 32 SFM
validation photos, seeds 3000-3007). Chosen on validation data (issue 13, session
11): on the SFM scenes of ``benchmarks/eval_fast_selection.py`` (seeds 3000-3015, both kinds, 1 px) 1e-6,
1e-5 and 1e-4 chose the same models on all 64 photos, with the same mesh (3.654 / 3.811 mm pure / mixed)
and flow (0.152 / 0.840) errors and median pose errors within 0.001 deg (2.404 / 2.364 deg at 1e-6,
2.403 / 2.365 at 1e-4); 1e-3: pure median pose 2.420. On 62 franck frames with detected landmarks 1e-4
chose as 1e-6 on every frame."""


def resolve_selection(family: str, full_fits=TUNED):
    """``full_fits`` of a model selection: the given value, or :data:`SELECTION_FULL_FITS` of ``family``
    when it is :data:`TUNED` (``None``: every model fitted fully; else an int >= 1)."""
    if full_fits is TUNED:
        if family not in SELECTION_FULL_FITS:
            fit_defaults("single", family)           # raises the error naming what is known
        return SELECTION_FULL_FITS[family]
    if full_fits is None:
        return None
    if isinstance(full_fits, bool) or not isinstance(full_fits, (int, np.integer)) or full_fits < 1:
        raise InputError(f"full_fits: expected None or an integer >= 1, got {full_fits!r}")
    return int(full_fits)


def fit_defaults(fit: str, family: str = "corpus") -> dict:
    """The tuned parameters of one fit for one model family (a copy: changing it changes nothing here).

    Parameters
    ----------
    fit : "single" | "joint" | "tensor" | "mixture" | "pruned"
    family : "corpus" | "sfm"

    Returns
    -------
    dict
        Parameter name -> value, as the fit function's keywords (``weights``: group -> weight).
    """
    if family not in DEFAULTS:
        raise UnknownNameError(f"family: unknown model family {family!r}; known: {', '.join(FAMILIES)}")
    if fit not in DEFAULTS[family]:
        raise UnknownNameError(f"fit: unknown fit {fit!r}; known: {', '.join(FITS)}")
    return copy.deepcopy(DEFAULTS[family][fit])


def resolve(fit: str, family: str = "corpus", **given) -> dict:
    """``given`` with every parameter left at its tuned default replaced by the stored value.

    A parameter is left at its default when it is :data:`TUNED`, or ``None`` for a parameter
    not in :data:`NONE_IS_A_VALUE`. Names :func:`fit_defaults` does not hold pass through unchanged.
    """
    if family not in DEFAULTS or fit not in DEFAULTS[family]:
        fit_defaults(fit, family)                   # raises the error naming what is known
    stored = DEFAULTS[family][fit]
    out = {}
    for name, value in given.items():
        unset = value is TUNED or (value is None and name not in NONE_IS_A_VALUE)
        if unset and name in stored:                # a copy of a stored dict (the weights), not the table's own
            value = dict(stored[name]) if isinstance(stored[name], dict) else stored[name]
        out[name] = value
    return out
