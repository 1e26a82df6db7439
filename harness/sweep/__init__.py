"""Sweeps: a sweep file validated into a typed spec (``spec.py``), expanded into cells and their
content-addressed stages (``plan.py``; a runner's resolved config, ``resolve.py``; the code
versions in each id, ``provenance.py``), run on Ray (``execute.py``: ``Sweep``; the local cluster,
``cluster.py``; what a worker runs for one stage, ``stages.py``), the run folder's records and
results tables (``store.py``, ``collect.py``; the episodes' outcomes, ``schema.py``), and what a
running sweep says about itself: cost estimates (``cost.py``), the ETA (``eta.py``), the progress
line and ``status.json`` (``progress.py``)."""
