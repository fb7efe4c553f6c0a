"""``skeleton``: the geometric centerline method (skeletonise the ink, widths from its distance
transform). The registry imports :mod:`.method` by name; nothing is imported here."""
