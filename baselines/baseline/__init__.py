"""``baseline``: the paper's Baseline (CalliMaster's f_theta trunk predicting 2-D centerlines, widths and
pen-down per temporal query; no physics). The registry imports :mod:`.method` by name; nothing is imported here."""
