"""CalliMaster (paper Sec. III-E/F): the single-stroke predictor g_phi (Stages II-III) so far.

``stroke`` holds the model, its targets and loss (the SE(3) B-spline is
:func:`callibench.geometry.se3_bspline_torch`); ``data`` the per-stroke synth and font datasets; ``weak`` the Stage III loss;
``train`` the training entry point; ``eval_stroke`` the per-stage evaluation.
"""
