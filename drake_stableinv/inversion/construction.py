"""Which reference dynamics for which system: :func:`MakeReferenceDynamics`.

The nonlinear inverses (:mod:`drake_stableinv.inversion.nonlinear`) need a
:class:`~drake_stableinv.inversion.reference_dynamics.ReferenceDynamics`; this module picks and
builds it from the system: the mechanical constructions for a system with the MechanicalModel
methods or a ``MultibodyPlant`` (:mod:`~drake_stableinv.inversion.mechanical_view`), the system's
own construction where the outputs' first ``r_i - 1`` derivatives are affine in the state, and the
nonlinear normal form (:mod:`~drake_stableinv.inversion.normal_form`) otherwise.
"""

from drake_stableinv.exceptions import RelativeDegreeError
from drake_stableinv.inversion.analysis import _ContextWithInputs
from drake_stableinv.inversion.evaluation import FAST_PATHS
from drake_stableinv.inversion.mechanical import IsMechanicalModel
from drake_stableinv.inversion.mechanical_view import MechanicalViewOf
from drake_stableinv.inversion.normal_form import (
    MechanicalOutputReferenceDynamics,
    NormalFormReferenceDynamics,
)
from drake_stableinv.inversion.reference_dynamics import (
    MechanicalReferenceDynamics,
    ReferenceDynamics,
    SystemReferenceDynamics,
)
from drake_stableinv.inversion.symbolic_model import SymbolicModelOf

__all__ = ["MakeReferenceDynamics", "KINDS", "SYSTEM_IF_AFFINE"]

#: The default of ``"min_energy"``: ``"system"`` where ``xi`` is affine in ``x``, else ``"auto"``.
SYSTEM_IF_AFFINE = "system-if-affine"

#: The named constructions of :func:`MakeReferenceDynamics`.
KINDS = ("auto", "mechanical", "system", "normal_form")


def MakeReferenceDynamics(system, report, context, u_port, y_port, kind="auto", fast_path="auto"):
    """The reference dynamics used by the nonlinear inverses.

    Parameters
    ----------
    system : System
    report : ZeroDynamicsReport
        At the start equilibrium.
    context : Context or None
    u_port, y_port : InputPort, OutputPort
    kind : {"auto", "mechanical", "system", "normal_form"} or ReferenceDynamics
        ``"mechanical"``: :class:`MechanicalReferenceDynamics` for ``y = C q + d``, or
        :class:`~drake_stableinv.inversion.normal_form.MechanicalOutputReferenceDynamics` for a
        nonlinear ``y = h(q)``, of a system with the MechanicalModel methods or a
        ``MultibodyPlant`` (:func:`~drake_stableinv.inversion.mechanical_view.MechanicalViewOf`);
        ``"system"``: :class:`SystemReferenceDynamics` (outputs whose first ``r_i - 1``
        derivatives are affine in ``x``); ``"normal_form"``:
        :class:`~drake_stableinv.inversion.normal_form.NormalFormReferenceDynamics` (symbolic Lie
        derivatives, any output); ``"auto"``: mechanical when available, else system where
        ``xi`` is affine in ``x``, else normal_form; an object implementing
        :class:`ReferenceDynamics` is used as is.
    fast_path : {"auto", "hooks", "symbolic", "none"}
        See :data:`FAST_PATHS`.

    Returns
    -------
    ReferenceDynamics

    Raises
    ------
    ValueError
        A construction that does not apply to the system (e.g. ``"system"`` for an output that is
        nonlinear in the state, ``"normal_form"`` for a system that does not convert to
        ``Expression``), or an unknown ``kind``.
    RelativeDegreeError
        The construction's relative degree differs from the linearization's.
    """
    if fast_path not in FAST_PATHS:
        raise ValueError(f"fast_path must be one of {FAST_PATHS}, got {fast_path!r}")
    lin = report.linearization
    if isinstance(kind, ReferenceDynamics):
        rd = kind
    elif kind in KINDS or kind == SYSTEM_IF_AFFINE:
        full = _ContextWithInputs(system, context)
        view = MechanicalViewOf(system, full, u_port, y_port, lin)

        def symbolic():
            return SymbolicModelOf(system, full, u_port, y_port)

        if kind == SYSTEM_IF_AFFINE:
            if view is not None:
                affine = view.linear_output
            else:
                model = symbolic()
                affine = model is None or model.XiIsAffine(report.relative_degree)
            kind = "system" if affine else "auto"
        if kind == "auto":
            if view is not None:
                kind = "mechanical"
            else:
                model = symbolic()
                xi_affine = model is None or model.XiIsAffine(report.relative_degree)
                kind = "system" if xi_affine else "normal_form"
        if kind == "mechanical":
            if view is None:
                raise ValueError(
                    "reference_dynamics='mechanical' needs a system with the MechanicalModel "
                    "methods (num_positions, MassMatrix, BiasTerm, InputMatrix, OutputMatrix) or a "
                    "continuous MultibodyPlant whose state is the system's, with an output of the "
                    "positions only")
            if not view.linear_output:
                rd = MechanicalOutputReferenceDynamics(view, report, fast_path)
            else:
                rd = MechanicalReferenceDynamics(system if IsMechanicalModel(system) else view,
                                                 fast_path)
            if rd.state_size != lin.x0.size:
                raise ValueError(
                    f"the mechanical model has 2 n_q = {rd.state_size} states but the system has "
                    f"{lin.x0.size}; the state must be [q, v]")
        elif kind == "system":
            if view is not None and not view.linear_output:
                raise ValueError(
                    "reference_dynamics='system' needs outputs that are affine in the state; this "
                    "output is a nonlinear function of the positions: use "
                    "reference_dynamics='auto' (or 'mechanical' / 'normal_form')")
            rd = SystemReferenceDynamics(system, context, u_port, y_port, report, fast_path,
                                         view=view)
        else:  # normal_form
            model = SymbolicModelOf(system, full, u_port, y_port, allow_multibody=True)
            if model is None:
                raise ValueError(
                    "reference_dynamics='normal_form' needs a system that converts to symbolic "
                    "Expression (ToSymbolic) for the Lie derivatives of its output; this one does "
                    "not (use a TemplateSystem plant, or a MultibodyPlant with an output of the "
                    "positions: reference_dynamics='mechanical')")
            rd = NormalFormReferenceDynamics(system, model, full, report)
    else:
        raise ValueError(
            f"reference_dynamics must be one of {list(KINDS)} or a ReferenceDynamics, "
            f"got {kind!r}"
        )
    if tuple(rd.relative_degree) != tuple(report.relative_degree):
        raise RelativeDegreeError(
            f"the {rd.name} reference dynamics has relative degree {rd.relative_degree} but the "
            f"linearization at the start equilibrium has {tuple(report.relative_degree)} (for a "
            "mechanical model the decoupling matrix C M^-1 B must be invertible)"
        )
    if rd.num_inputs != lin.u0.size:
        raise ValueError("the reference dynamics and the system have different input sizes")
    return rd
