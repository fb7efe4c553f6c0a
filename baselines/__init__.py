"""Methods the benchmark compares, one folder per family, installed as ``callibench.baselines``.

Each family folder has fixed file names: ``method.py`` (its Method classes), ``config.json``,
``README.md`` (what it follows and what it simplifies), and ``train.py`` and small weights
where it learns. A method is registered by one line in :data:`callibench.methods.BASELINES`.
The families present are the subfolders of this one.
"""
