"""The MERL tabulation grid (Matusik et al. 2003) in Rusinkiewicz half/difference angles.

Angles are in radians. The local shading frame has the surface normal along +z; the half vector
lies in the x-z plane (phi_h = 0, which loses nothing for isotropic BRDFs). A table is stored as an
array of shape ``(90, 90, 180, 3)``: theta_h index, theta_d index, phi_d index, linear RGB.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

N_THETA_H = 90
N_THETA_D = 90
N_PHI_D = 180
SHAPE = (N_THETA_H, N_THETA_D, N_PHI_D)
N_CELLS = N_THETA_H * N_THETA_D * N_PHI_D


# Indices are computed with a tolerance of 1e-9 of a cell so that the angles of cell_angles(), which
# sit exactly on the lower edges, map back to their own cell despite rounding.
_EDGE_TOLERANCE = 1e-9


def theta_h_index(theta_h: np.ndarray) -> np.ndarray:
    """MERL index of half-vector elevations ``theta_h`` (radians): square-root spacing, clamped."""
    t = np.clip(np.asarray(theta_h, dtype=np.float64), 0.0, None) / (np.pi / 2)
    return np.clip(np.floor(np.sqrt(t) * N_THETA_H + _EDGE_TOLERANCE), 0, N_THETA_H - 1).astype(np.intp)


def theta_d_index(theta_d: np.ndarray) -> np.ndarray:
    """MERL index of difference-vector elevations ``theta_d`` (radians): uniform spacing, clamped."""
    t = np.asarray(theta_d, dtype=np.float64) / (np.pi / 2)
    return np.clip(np.floor(t * N_THETA_D + _EDGE_TOLERANCE), 0, N_THETA_D - 1).astype(np.intp)


def phi_d_index(phi_d: np.ndarray) -> np.ndarray:
    """MERL index of difference azimuths ``phi_d`` (radians), folded into [0, pi) by reciprocity."""
    p = np.mod(np.asarray(phi_d, dtype=np.float64), np.pi)
    return np.clip(np.floor(p / np.pi * N_PHI_D + _EDGE_TOLERANCE), 0, N_PHI_D - 1).astype(np.intp)


def cell_angles() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angles (theta_h, theta_d, phi_d) in radians that each MERL index stands for, as 1-D arrays.

    These are the lower edges of the cells, MERL's own convention: index 0 of theta_h is the exact
    specular direction, which carries most of the variance of shiny materials. (Evaluating the neural
    reconstructions at lower edges also agreed best with the authors' published coordinates, against
    cell centres and Nielsen's offsets.)
    """
    theta_h = (np.arange(N_THETA_H) / N_THETA_H) ** 2 * (np.pi / 2)
    theta_d = np.arange(N_THETA_D) / N_THETA_D * (np.pi / 2)
    phi_d = np.arange(N_PHI_D) / N_PHI_D * np.pi
    return theta_h, theta_d, phi_d


@dataclass(frozen=True)
class Grid:
    """Per-cell geometry of the MERL grid, flattened in MERL order (phi_d fastest, then theta_d, theta_h).

    Every array has ``N_CELLS`` rows. Directions are unit vectors in the local shading frame (+z normal).
    """

    theta_h: np.ndarray
    theta_d: np.ndarray
    phi_d: np.ndarray
    half: np.ndarray  # (N, 3) half vector, phi_h = 0
    diff: np.ndarray  # (N, 3) difference vector in the half-vector frame
    wi: np.ndarray  # (N, 3) incident direction
    wo: np.ndarray  # (N, 3) outgoing direction

    @property
    def cos_i(self) -> np.ndarray:
        return self.wi[:, 2]

    @property
    def cos_o(self) -> np.ndarray:
        return self.wo[:, 2]

    @property
    def cos_product(self) -> np.ndarray:
        """cos(theta_i) * cos(theta_o), the weight of the log-relative mapping (may be negative)."""
        return self.wi[:, 2] * self.wo[:, 2]


def _rotate_y(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([v[:, 0] * c + v[:, 2] * s, v[:, 1], -v[:, 0] * s + v[:, 2] * c], axis=1)


def half_diff_to_io(theta_h, theta_d, phi_d) -> tuple[np.ndarray, np.ndarray]:
    """Incident and outgoing unit directions (local frame, +z normal) for half/difference angles (radians).

    With phi_h = 0 the difference vector d is rotated by theta_h about y; the outgoing direction is d
    reflected about the half vector. Inputs broadcast; outputs have shape (N, 3).
    """
    theta_h, theta_d, phi_d = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64).reshape(-1) for a in (theta_h, theta_d, phi_d))
    )
    sd = np.sin(theta_d)
    d = np.stack([sd * np.cos(phi_d), sd * np.sin(phi_d), np.cos(theta_d)], axis=1)
    d_reflected = d * np.array([-1.0, -1.0, 1.0])
    return _rotate_y(d, theta_h), _rotate_y(d_reflected, theta_h)


def io_to_half_diff(wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rusinkiewicz angles (theta_h, theta_d, phi_d) in radians of unit direction pairs (N, 3), local frame.

    phi_d is returned in [0, 2 pi); fold it with ``phi_d_index`` for MERL lookups.
    """
    wi = np.asarray(wi, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    h = wi + wo
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    theta_h = np.arccos(np.clip(h[..., 2], -1.0, 1.0))
    phi_h = np.arctan2(h[..., 1], h[..., 0])
    # Bring wi into the half-vector frame: rotate by -phi_h about z, then by -theta_h about y.
    c, s = np.cos(-phi_h), np.sin(-phi_h)
    x = wi[..., 0] * c - wi[..., 1] * s
    y = wi[..., 0] * s + wi[..., 1] * c
    z = wi[..., 2]
    c, s = np.cos(-theta_h), np.sin(-theta_h)
    dx = x * c + z * s
    dz = -x * s + z * c
    theta_d = np.arccos(np.clip(dz, -1.0, 1.0))
    phi_d = np.mod(np.arctan2(y, dx), 2 * np.pi)
    return theta_h, theta_d, phi_d


@lru_cache(maxsize=1)
def merl_grid() -> Grid:
    """Geometry of every MERL cell at the angles of :func:`cell_angles`; cached, arrays are read-only."""
    th, td, pd = cell_angles()
    TH, TD, PD = (a.reshape(-1) for a in np.meshgrid(th, td, pd, indexing="ij"))
    # half_diff_to_io's formulas, with each angle's sine and cosine taken on its own axis (90, 90 and
    # 180 values) and broadcast, instead of on all 1.46 million cells: the same products, bit for bit,
    # in 0.3 s instead of 0.8 s (every build starts with this grid).
    sh, ch = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    sd, cd = np.sin(td)[None, :, None], np.cos(td)[None, :, None]
    dx, dy, dz = sd * np.cos(pd), sd * np.sin(pd), cd
    shape = (len(th), len(td), len(pd), 3)

    def vectors(x, y, z):
        out = np.empty(shape)
        out[..., 0], out[..., 1], out[..., 2] = x, y, z
        return out.reshape(-1, 3)

    half = vectors(sh, 0.0, ch)
    diff = vectors(dx, dy, dz)
    # _rotate_y by theta_h of d (incident) and of d reflected about the half vector, (-x, -y, z) (outgoing).
    wi = vectors(dx * ch + dz * sh, dy, -dx * sh + dz * ch)
    wo = vectors(-dx * ch + dz * sh, -dy, dx * sh + dz * ch)
    grid = Grid(TH, TD, PD, half, diff, wi, wo)
    for array in (TH, TD, PD, half, diff, wi, wo):
        array.flags.writeable = False
    return grid


def flat_index(i_theta_h, i_theta_d, i_phi_d) -> np.ndarray:
    """Flat MERL index ``phi_d + 180 * (theta_d + 90 * theta_h)`` of integer cell indices."""
    return np.asarray(i_phi_d) + N_PHI_D * (np.asarray(i_theta_d) + N_THETA_D * np.asarray(i_theta_h))


def lookup(table: np.ndarray, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """Nearest-cell lookup of a MERL table (90, 90, 180, C) for direction pairs (N, 3) -> (N, C), 1/sr."""
    th, td, pd = io_to_half_diff(wi, wo)
    flat = flat_index(theta_h_index(th), theta_d_index(td), phi_d_index(pd))
    return table.reshape(N_CELLS, -1)[flat]
