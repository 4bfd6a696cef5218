"""Gains of the Chapter 6 tracking designs: the joint PD law (6.69)-(6.70) and computed torque (6.71)."""

import dataclasses
from dataclasses import dataclass

import numpy as np

from drake_stableinv.control.approaches import PdGains

#: The thesis's joint PD gains (6.70), ``Kp = Kd = diag(0.5, 0.375)`` [N m/rad], [N m s/rad].
THESIS_GAINS = {"Kp": ((0.5, 0.0), (0.0, 0.375)), "Kd": ((0.5, 0.0), (0.0, 0.375))}
#: Computed-torque gains (6.71) tuned for the smallest worst tip error of the default arm and
#: reference from rest at t = 0 (:func:`TuneComputedTorqueGains`: diagonal gains, Nelder-Mead on
#: their logarithms, 200 simulations from the thesis's gains; worst tip error 6.267 -> 3.421 deg.
#: A second start, ``Kd`` ten times lower, ended at 3.657 deg after 120).
TUNED_COMPUTED_TORQUE_GAINS = {"Kp": ((0.6877, 0.0), (0.0, 0.06294)),
                               "Kd": ((0.5653, 0.0), (0.0, 0.06233))}


def _Matrix2(value, name):
    """A 2x2 gain from a number, a diagonal of 2 or a 2x2 nested list (finite)."""
    if isinstance(value, bool):
        raise ValueError(f"gain {name} must be numbers, got {value!r}")
    try:
        K = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"gain {name} must be a number, a list of 2 or a 2x2 list, got "
                         f"{value!r}") from err
    if K.ndim == 0:
        K = K * np.eye(2)
    elif K.shape == (2,):
        K = np.diag(K)
    if K.shape != (2, 2):
        raise ValueError(f"gain {name} must be a number, a list of 2 (the diagonal) or a 2x2 "
                         f"list, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"gain {name} must be finite, got {value!r}")
    return tuple(tuple(float(v) for v in row) for row in K)


@dataclass(frozen=True)
class TwoLinkGains:
    """Gains of the tracking designs, 2x2 matrices (a number or a diagonal of 2 is expanded).

    Parameters
    ----------
    Kp, Kd : 2x2
        Joint PD law (6.69) of the stable-inversion tracking [N m/rad], [N m s/rad]; also the
        "same gains" computed-torque run.  Thesis (6.70): ``diag(0.5, 0.375)`` both.
    ct_Kp, ct_Kd : 2x2
        Gains of the tuned computed-torque baseline (default
        :data:`TUNED_COMPUTED_TORQUE_GAINS`).

    Raises
    ------
    ValueError
        Shapes or non-finite values.
    """

    Kp: tuple = THESIS_GAINS["Kp"]
    Kd: tuple = THESIS_GAINS["Kd"]
    ct_Kp: tuple = TUNED_COMPUTED_TORQUE_GAINS["Kp"]
    ct_Kd: tuple = TUNED_COMPUTED_TORQUE_GAINS["Kd"]

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _Matrix2(getattr(self, f.name), f.name))

    def PdGains(self, num_positions: int = 6) -> PdGains:
        """The PD law (6.68) on ``theta`` as :class:`~drake_stableinv.control.approaches.PdGains`.

        Parameters
        ----------
        num_positions : int
            ``n``, the plant's generalized coordinates (6 for two modes per link).

        Returns
        -------
        PdGains
            ``S`` ``(2, n)`` selects the joint angles ``theta`` of ``q``; ``Kp``, ``Kd`` ``(2, 2)``.
        """
        S = np.zeros((2, num_positions))
        S[0, 0] = S[1, 1] = 1.0
        return PdGains(S=S, Kp=np.array(self.Kp), Kd=np.array(self.Kd))

    def StateGain(self, num_positions: int = 6, computed_torque: bool = False) -> np.ndarray:
        """The PD law (6.68) as a state gain ``K``, ``gamma(x) = -K x``.

        Parameters
        ----------
        num_positions : int
            ``n``, the plant's generalized coordinates.
        computed_torque : bool
            The gains ``ct_Kp``, ``ct_Kd`` of the tuned computed-torque PD part instead of
            ``Kp``, ``Kd``.

        Returns
        -------
        (2, 2 n) ndarray
            The proportional gain on the joint angles, the derivative gain on the joint rates,
            zero on the deflections.
        """
        pd = self.PdGains(num_positions)
        if computed_torque:
            pd = PdGains(S=pd.S, Kp=np.array(self.ct_Kp), Kd=np.array(self.ct_Kd))
        return pd.StateGain()

    def to_dict(self):
        """The gains as a JSON-ready dict of 2x2 lists."""
        return {f.name: [list(r) for r in getattr(self, f.name)] for f in dataclasses.fields(self)}
