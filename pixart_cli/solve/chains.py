"""Transform chains of a job's blocks: ``X_cam = A S B X_board`` with ``A``, ``B`` products of
global transforms (inverted where a link is not direct) around the block's one sequence ``S``."""

from __future__ import annotations

import numpy as np

from pixart_cli import geometry

Link = tuple[str, bool, bool]   # (transform name, is a sequence, direct)


def split_chain(chain: list[Link]) -> tuple[list[Link], list[Link]]:
    """(links before the sequence, links after it)."""
    k = next(i for i, (_, is_seq, _) in enumerate(chain) if is_seq)
    return chain[:k], chain[k + 1:]


def compose_links(links: list[Link], T: dict[str, np.ndarray | None]) -> np.ndarray | None:
    """Product of the links' transforms (inverse where not direct); None if one is unknown."""
    out = np.eye(4)
    for name, _, direct in links:
        Ti = T.get(name)
        if Ti is None:
            return None
        out = out @ (Ti if direct else geometry.invert(Ti))
    return out


def chain_values(chain: list[Link], T: dict[str, np.ndarray | None]
                 ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``A`` (the links before the sequence) and ``B`` (after it) of a block's chain at ``T``
    (:func:`compose_links`: None where a transform has no value)."""
    head, tail = split_chain(chain)
    return compose_links(head, T), compose_links(tail, T)


def flatten_pose(S: np.ndarray, z: float) -> np.ndarray:
    """The nearest pose flat at height z: board z along +/- output z, rotated about z (the yaw
    of the board's x axis). ``S`` (4, 4) or a stack (..., 4, 4), all at once."""
    S = np.asarray(S, dtype=float)
    theta = np.arctan2(S[..., 1, 0], S[..., 0, 0])   # column 0 is the same whether flipped or not
    c, s = np.cos(theta), np.sin(theta)
    sign = np.where(S[..., 2, 2] < 0, -1.0, 1.0)     # upside down: Rz(theta) diag(1, -1, -1)
    out = np.zeros(S.shape)
    out[..., 0, 0], out[..., 0, 1] = c, -s * sign
    out[..., 1, 0], out[..., 1, 1] = s, c * sign
    out[..., 2, 2] = sign
    out[..., 0, 3], out[..., 1, 3], out[..., 2, 3], out[..., 3, 3] = S[..., 0, 3], S[..., 1, 3], z, 1.0
    return out
