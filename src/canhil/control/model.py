"""The design plant as plain matrices, and the stabilisability test every synthesis runs first.

``control`` takes matrices, not vehicle objects (the CLI builds them from the vehicle model), so that the
design code can be checked and reused without the plant simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from canhil.errors import DesignError, InputError


@dataclass(frozen=True)
class DesignPlant:
    """ξ̇ = (A0 + λ·E·F)ξ + B·u + Bw·w, |λ| ≤ 1, measured y = C·ξ; u in newtons (unscaled).

    ``Cz`` is the H∞ performance output z = Cz·ξ (identity when None: the paper's C̃2).
    """

    A0: np.ndarray
    B: np.ndarray
    E: np.ndarray
    F: np.ndarray
    Bw: np.ndarray
    C: np.ndarray
    Cz: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("A0", "B", "E", "F", "Bw", "C"):
            object.__setattr__(self, name, np.atleast_2d(np.asarray(getattr(self, name), dtype=float)))
        n = self.A0.shape[0]
        cz = np.eye(n) if self.Cz is None else np.atleast_2d(np.asarray(self.Cz, dtype=float))
        object.__setattr__(self, "Cz", cz)
        shapes = {"A0": (n, n), "B": (n, 1), "E": (n, 1), "F": (1, n), "Bw": (n, None), "C": (None, n),
                  "Cz": (None, n)}
        for name, (rows, cols) in shapes.items():
            shape = getattr(self, name).shape
            if (rows is not None and shape[0] != rows) or (cols is not None and shape[1] != cols):
                raise InputError(f"design plant matrix {name!r} has shape {shape}, expected {(rows, cols)}")
            if not np.all(np.isfinite(getattr(self, name))):
                raise InputError(f"design plant matrix {name!r} is not finite")

    @property
    def n(self) -> int:
        return self.A0.shape[0]

    def A(self, lam: float) -> np.ndarray:
        return self.A0 + lam * (self.E @ self.F)

    def scaled(self, u_max: float) -> DesignPlant:
        """The same plant with input u/u_max, so that the LMI blocks are O(1) (B scaled, nothing else)."""
        return DesignPlant(self.A0, self.B * u_max, self.E, self.F, self.Bw, self.C, self.Cz)

    def in_coordinates(self, T: np.ndarray) -> DesignPlant:
        """The same plant in the state ξ̂ with ξ = T·ξ̂ (w, u, y and z unchanged, so the same H∞ problem)."""
        Ti = np.linalg.inv(T)
        return DesignPlant(Ti @ self.A0 @ T, Ti @ self.B, Ti @ self.E, self.F @ T, Ti @ self.Bw, self.C @ T,
                           self.Cz @ T)

    def output_scaling(self) -> np.ndarray:
        """T = diag(1/|Cz_ii|) for a diagonal performance output (then z = ξ̂), else the identity."""
        cz = self.Cz
        if cz.shape == (self.n, self.n) and np.allclose(cz, np.diag(np.diag(cz))) and np.all(np.diag(cz) != 0):
            return np.diag(1.0 / np.abs(np.diag(cz)))
        return np.eye(self.n)


def uncontrollable_modes(A: np.ndarray, B: np.ndarray, *, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues s of A with Re s ≥ 0 where rank [sI − A, B] < n (the PBH test)."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.atleast_2d(np.asarray(B, dtype=float))
    n = A.shape[0]
    bad: list[complex] = []
    for s in np.linalg.eigvals(A):
        if s.real < -tol or any(abs(s - b) <= tol * max(1.0, abs(s)) for b in bad):
            continue
        sv = np.linalg.svd(np.hstack([s * np.eye(n) - A, B]), compute_uv=False)
        if np.sum(sv > tol * max(1.0, sv[0])) < n:
            bad.append(complex(s))
    return bad


def require_stabilisable(A: np.ndarray, B: np.ndarray, what: str = "the design plant") -> None:
    """Raise DesignError when some non-decaying mode cannot be moved by the input (no gain can stabilise)."""
    n = np.atleast_2d(A).shape[0]
    bad = uncontrollable_modes(A, B)
    if bad:
        s = bad[0]
        rank = np.linalg.matrix_rank(np.hstack([s * np.eye(n) - A, B]))
        raise DesignError(
            f"{what} is not stabilisable: PBH rank [sI - A, B] = {rank} < {n} at s = {s.real:.3g}"
            f"{f'{s.imag:+.3g}j' if s.imag else ''} (a mode no input can move; no controller exists)"
        )
