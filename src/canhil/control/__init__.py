"""Lateral control: LMI synthesis (cvxpy), LQR baselines, independent verification, the runtime law and the
inner force loop. Takes matrices and plain values only (never imports ``canhil.vehicle``); the runtime part
(:mod:`canhil.control.law`, :mod:`canhil.control.inner`) imports neither numpy-heavy design code nor cvxpy."""
