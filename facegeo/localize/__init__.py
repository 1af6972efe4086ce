"""Landmark localization on images (thesis chapter 2): 2D point distribution model (``pdm``),
sparse shape registration with per-point occlusion flags (``register``, Algorithms 1-3), its
training sets and cached default model (``training``), synthetic occluders (``occluders``), the
MediaPipe face detector (``facedetect``, extra ``occlusion``) and eye centres (``eyes``; rendered
training faces with known pupils in ``eyes_synth``, packaged model ``data/eye_model.npz``).

It sits above :mod:`facegeo.landmarks` (the iBUG-68 scheme, files, dlib adapter), beside the
fits: training renders the corpus, so it may use ``render``, ``corpus`` and ``camera``.
"""
