"""Methods built into callibench: ``oracle`` (a reference) and ``skeleton`` (geometric).

The paper's baselines (CalliMaster, CalliRewrite, G-HTR, the centerline Baseline) live
under ``baselines/``; these two need nothing but the package itself.
"""
