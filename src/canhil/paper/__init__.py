"""The paper's experiment end to end: every run in virtual time over the emulated bus, then measures, figures,
``metrics.json`` and ``results.md`` with the paper's claims checked against this run's numbers.

``experiment`` runs the matrix, ``measures`` turns one run into numbers, ``claims`` judges the claims,
``figures`` draws the paper's Figures 2–15 and the loop-delay histograms, ``report`` writes the files.
"""
