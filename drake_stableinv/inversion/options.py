"""Options of the nonlinear stable inverses (``method="min_energy"`` and ``"sweep"``).

:func:`drake_stableinv.ComputeStableInverse` collects its arguments and keyword options into one
:class:`NonlinearOptions`, validated once when it is made, which the nonlinear driver
(:mod:`drake_stableinv.inversion.nonlinear`) reads.
"""

from dataclasses import dataclass, fields

from drake_stableinv.inversion.result import StableInverseResult

__all__ = ["NonlinearOptions", "NONLINEAR_METHODS"]

#: The nonlinear methods: minimum-energy exact tracking (Sec. 3.2) and the iterated sweep
#: (Appendix A).
NONLINEAR_METHODS = ("min_energy", "sweep")

# Arguments of ComputeStableInverse itself (not keyword options).
_ARGUMENTS = ("method", "tolerance", "window", "time_step")


@dataclass(frozen=True)
class NonlinearOptions:
    """The arguments and keyword options of a nonlinear stable inverse, validated.

    Attributes
    ----------
    method : {"min_energy", "sweep"}
        ``"min_energy"``: the minimum-energy problem (OCD) (3.41)-(3.42) of Sec. 3.2 on a longer
        solve window, by Gauss-Newton (SQP) steps; ``"sweep"``: the two-point problem
        (2.29)-(2.30) with the boundary conditions (A.6)-(A.9) of Appendix A, by Newton steps.
    tolerance : float
        In ``(0, 1)`` (default 1e-8).  Convergence tolerance of the iteration (relative change of
        ``z`` per step, or the remaining change predicted from the contraction rate) and the
        relative deviation of ``(x_d, u_d)`` from the equilibria allowed at both ends of the
        window.
    window : (t_a, t_b) or None
        Returned time span [s]; it must contain ``[t0, tf]``.  ``None``: ``[t0 - ln(1/tolerance) /
        min Re(lambda_u), tf + ln(1/tolerance) / min |Re(lambda_s)|]`` with the slowest unstable
        rate of the zero dynamics at the start equilibrium and the slowest stable one at the end
        equilibrium (a side without such modes gets no preview; see ``extend_window``).  A user
        window on which the inverse has not decayed to ``tolerance`` raises ``PreviewWindowError``.
    time_step : float or None
        A uniform grid: the largest sample step [s] (each smooth segment of the reference is
        divided uniformly).  ``None`` (default): an error-controlled grid (``mesh``), or with
        ``mesh="uniform"`` the step ``0.1 / max(2 pi / (tf - t0), |lambda|)`` over the eigenvalues
        ``lambda`` of the zero dynamics at both equilibria (at most ``(tf - t0) / 50``): the error
        of Hermite-Simpson collocation grows like ``(h |lambda|)^4``; the cost is linear in the
        number of samples.  Recorded as ``info["time_step"]`` (the largest step of the grid).
    feedback : (m, n) array_like, callable or None
        Pre-stabilizing feedback ``gamma(x)`` of Approach I (Sec. 4.1): a gain ``K`` for
        ``gamma(x) = -K (x - x_eq,a)``, or a callable of one state ``(n,)`` returning ``(m,)``
        (its Jacobian by central differences, step ``1e-6 (1 + |x_j|)``); a gain of another shape
        or with non-finite entries is a ``ValueError``.  The reference dynamics of the plant and
        of the stabilized plant are identical (Sec. 4.1), so ``"sweep"`` computes the same
        inverse with or without it; ``"min_energy"`` minimizes ``sum_k w_k |nu_k - nu_ref,k|^2``
        with ``nu = u - gamma(x)`` instead of ``nu = u``.  ``u_d`` is always the full input;
        ``info["nu_d"]`` is the ``PiecewisePolynomial`` ``nu_d = u_d - gamma(x_d)`` for driving
        the stabilized plant (None without feedback) and ``info["feedback"]`` describes the
        feedback.  Default None.
    continuation : None, int or "auto"
        Continuation in the amplitude of the move: ``k`` steps solve the moves ``y0 + (j/k) (y_d -
        y0)``, ``j = 1 .. k`` (:class:`~drake_stableinv.inversion.nonlinear.ScaledReference`), the
        first from a smoothstep blend of the two equilibria, the others from a secant prediction
        from the previous solutions (the last solution when the prediction has a singular
        decoupling matrix); the intermediate ones are solved to ``max(tolerance, 1e-4)``.  ``None``
        or 1: no continuation.  ``"auto"`` (default): 1 step, after a ``ConvergenceError`` 4, then
        16 (the last error is raised).  Anything else is a ``ValueError``.  Recorded as
        ``info["continuation_steps"]`` and ``info["iterations_per_step"]``.
    max_iterations : int
        Positive; the most Newton (Gauss-Newton) iterations per continuation step (default 30);
        ``ConvergenceError`` when they do not reach ``tolerance``.
    reference_dynamics : {"auto", "mechanical", "system", "normal_form"}, ReferenceDynamics or None
        Construction of the reference dynamics
        (:func:`~drake_stableinv.inversion.reference_dynamics.MakeReferenceDynamics`):
        ``"mechanical"`` (``M(q) vdot + c = B u`` with ``y = C q + d`` or a nonlinear ``y = h(q)``:
        a system with the MechanicalModel methods or a ``MultibodyPlant``), ``"system"``
        (``SystemReferenceDynamics``, through the Drake system itself, for outputs whose first
        ``r_i - 1`` derivatives are affine in the state), ``"normal_form"`` (the nonlinear normal
        form from the symbolic Lie derivatives of any output), ``"auto"`` (mechanical when
        available, else system where it applies, else normal_form), or a hand-made
        ``ReferenceDynamics`` used as is.  ``None`` (default): for ``"min_energy"`` ``"system"``
        where it applies, else ``"auto"``; ``"auto"`` for ``"sweep"``.  Its ``name`` is recorded
        as ``info["reference_dynamics"]``.
    decoupling_tolerance : float
        In ``(0, 1)`` (default 1e-8).  A point of an iterate where the smallest singular value of
        the decoupling matrix ``beta`` (2.13) is below ``decoupling_tolerance`` times its value at
        the start equilibrium, or where its determinant has the other sign, raises
        ``RelativeDegreeError`` with the time and the state; so does a failed iteration that came
        below ``sqrt(decoupling_tolerance)``.  The smallest ratio on the solution is
        ``info["min_decoupling_ratio"]``.
    extend_window : bool
        With ``window=None``: when ``(x_d, u_d)`` has not decayed to ``tolerance`` at an end of the
        window, lengthen that side (by ``1.2 ln(deviation / tolerance)`` over the slowest unstable
        rate at the start / stable rate at the end, plus 5 % of that side's preview) and solve
        again, at most 5 windows in all (default True).  False: raise ``PreviewWindowError`` with
        the window needed instead.  No effect on a user window.
    solve_window : (T_a, T_b) or None
        ``"min_energy"`` only (``ValueError`` with ``"sweep"``): the window [s] of the optimization,
        which must contain the returned window.  ``None``: ``T_a = min(t_a, t0 - ln(1000 /
        tolerance) / min(lambda_u, |lambda_s|))`` with the slowest unstable and stable rates at
        the start equilibrium (``t0 - ln(1 / tolerance) / lambda_u`` in place of the second term
        without stable modes there) and the mirror image at the end, so that the boundary layers
        of the finite window have decayed on the returned window.  Recorded as
        ``info["solve_window"]`` (for ``"sweep"`` the window itself).
    fast_path : {"auto", "hooks", "symbolic", "none"}
        How the model is evaluated at many samples (:mod:`~drake_stableinv.inversion.evaluation`):
        the model's batch hooks, its equations compiled from ``Expression``, or per sample
        through the model (``"none"``: AutoDiffXd where Jacobians are needed, float values);
        ``"auto"`` (default) the first available.  A requested path that is not
        available is a ``ValueError``; a hand-made ``reference_dynamics`` ignores it.  The path
        used is ``info["fast_path"]``.
    initial_guess : StableInverseResult or None
        Warm start (continuation in the duration): a previous inverse of the same ``system``,
        ports and output, possibly of a move with another ``[t0, tf]`` and window.  Its state
        ``x_d`` is mapped onto the new grid by affine time scaling: the old move ``[t0', tf']``
        onto ``[t0, tf]``, the old tails ``[t_a', t0']`` and ``[tf', t_b']`` onto the new ones
        ``[t_a, t0]`` and ``[tf, t_b]`` (held constant beyond them, e.g. on a longer
        ``"min_energy"`` solve window); its internal coordinates ``z`` are the Newton starting
        iterate, solved in one step: ``continuation`` is then ignored and a failure is a
        ``ConvergenceError`` (retry without the guess for the amplitude continuation).  Not a
        ``StableInverseResult``, or samples of the wrong shape (``x_samples`` not ``(n, N)`` with
        ``N`` sample times, non-finite values, a reference without ``tf > t0``): ``ValueError``.
        Recorded as ``info["initial_guess"]`` (the old ``[t0', tf']`` [s], or None).  Default
        None.
    mesh : {"auto", "adaptive", "uniform"}
        The sample grid (:mod:`~drake_stableinv.inversion.mesh`).  ``"adaptive"``: nodes placed
        by a local error estimate of the Hermite-Simpson collocation and of the returned
        trajectories, refined until the estimated relative error of ``(x_d, u_d)`` (the global
        error at the nodes and the interpolation error between them) is below ``tolerance``;
        the number of samples follows the accuracy and the excited time scales, not the window
        length.  ``"uniform"``: the steps of ``time_step``.  ``"auto"`` (default): uniform when a
        ``time_step`` is given, else adaptive.  ``"adaptive"`` with a ``time_step`` is a
        ``ValueError``.  Recorded as ``info["mesh"]`` (kind, passes, estimated error, nodes).
    tails : {"auto", "exact", "collocated"}
        ``"exact"`` (``"sweep"`` only, else ``ValueError``): where the reference rests, the
        inverse is the decaying solution of the zero dynamics linearized at the start / end
        equilibrium, in closed form from the junctions where the nonlinear part is below the
        tolerance (:mod:`~drake_stableinv.inversion.tails`); only the part between them is
        collocated and the window costs no samples.  ``"collocated"``: the whole window is
        collocated.  ``"auto"`` (default): exact for ``"sweep"`` with an adaptive mesh, else
        collocated.  Recorded as ``info["tails"]`` (junctions, pieces) and
        ``info["collocated_window"]``.
    discretization : {"hermite-simpson", "hp"}
        The collocation of the reference dynamics.  ``"hermite-simpson"`` (default): 4th-order
        Hermite-Simpson on the grid of ``mesh``.  ``"hp"``: Legendre-Gauss-Lobatto collocation of
        a degree chosen per interval from the decay of its Legendre coefficients, intervals split
        where that degree would be too high (:mod:`~drake_stableinv.inversion.spectral`); with
        ``method="sweep"``, closed-form tails and no ``time_step`` only (``ValueError``
        otherwise).  Recorded in ``info["mesh"]`` (intervals, degrees, nodes).

    Raises
    ------
    ValueError
        An option out of its range (the checks that need the system, such as the shape of a
        feedback gain or of ``initial_guess``, are made when the inverse is computed).
    """

    method: str
    tolerance: float = 1e-8
    window: tuple | None = None
    time_step: float | None = None
    feedback: object = None
    continuation: object = "auto"
    max_iterations: int = 30
    reference_dynamics: object = None
    decoupling_tolerance: float = 1e-8
    extend_window: bool = True
    solve_window: tuple | None = None
    fast_path: str = "auto"
    initial_guess: object = None
    mesh: str = "auto"
    tails: str = "auto"
    discretization: str = "hermite-simpson"

    def __post_init__(self):
        if self.method not in NONLINEAR_METHODS:
            raise ValueError(f"unknown nonlinear method {self.method!r}")
        if not 0.0 < self.tolerance < 1.0:
            raise ValueError(f"tolerance must be in (0, 1), got {self.tolerance}")
        it = self.max_iterations
        if not (isinstance(it, int) and it >= 1):
            raise ValueError(f"max_iterations must be a positive int, got {it!r}")
        if not 0.0 < self.decoupling_tolerance < 1.0:
            raise ValueError(
                f"decoupling_tolerance must be in (0, 1), got {self.decoupling_tolerance}")
        c = self.continuation
        if not (c is None or c == "auto"
                or (isinstance(c, int) and not isinstance(c, bool) and c >= 1)):
            raise ValueError(f"continuation must be None, 'auto' or a positive int, got {c!r}")
        if self.solve_window is not None and self.method != "min_energy":
            raise ValueError("solve_window is an option of method 'min_energy' only")
        if self.mesh not in ("auto", "adaptive", "uniform"):
            raise ValueError(f"mesh must be 'auto', 'adaptive' or 'uniform', got {self.mesh!r}")
        if self.mesh == "adaptive" and self.time_step is not None:
            raise ValueError("mesh='adaptive' places its own nodes; a time_step sets a uniform grid "
                             "(give one of them)")
        if self.tails not in ("auto", "exact", "collocated"):
            raise ValueError(f"tails must be 'auto', 'exact' or 'collocated', got {self.tails!r}")
        if self.tails == "exact" and self.method != "sweep":
            raise ValueError("tails='exact' is an option of method 'sweep' (the minimum-energy "
                             "problem is posed on its solve window)")
        if self.discretization not in ("hermite-simpson", "hp"):
            raise ValueError("discretization must be 'hermite-simpson' or 'hp', got "
                             f"{self.discretization!r}")
        if self.discretization == "hp" and (self.method != "sweep" or self.time_step is not None
                                            or self.mesh == "uniform" or self.tails == "collocated"):
            raise ValueError("discretization='hp' is an option of method 'sweep' with closed-form "
                             "tails and no time_step or uniform mesh (it places its own nodes)")
        if self.initial_guess is not None and not isinstance(self.initial_guess,
                                                             StableInverseResult):
            raise ValueError("initial_guess must be a StableInverseResult (a previous inverse of "
                             f"the same system and output), got {type(self.initial_guess).__name__}")

    @classmethod
    def FromKeywords(cls, method, *, tolerance, window, time_step, **options):
        """The options of :func:`drake_stableinv.ComputeStableInverse` for ``method``.

        Parameters
        ----------
        method : {"min_energy", "sweep"}
        tolerance, window, time_step
            The arguments of the same names of ``ComputeStableInverse`` (see the attributes).
        **options
            Its keyword options: the other attributes, by name.

        Returns
        -------
        NonlinearOptions

        Raises
        ------
        ValueError
            An unknown option (the message lists the valid ones) or a value out of range.
        """
        valid = {f.name for f in fields(cls)} - set(_ARGUMENTS)
        unknown = set(options) - valid
        if unknown:
            raise ValueError(
                f"unknown options {sorted(unknown)}; valid options of the nonlinear methods: "
                f"{sorted(valid)}")
        return cls(method, tolerance, window, time_step, **options)

    @property
    def continuation_steps(self) -> list:
        """The numbers of continuation steps to try in turn (one try with ``initial_guess``)."""
        if self.initial_guess is not None or self.continuation is None:
            return [1]
        if self.continuation == "auto":
            return [1, 4, 16]
        return [self.continuation]

    @property
    def adaptive(self) -> bool:
        """Whether the grid is error-controlled (``mesh`` resolved)."""
        return self.mesh == "adaptive" or (self.mesh == "auto" and self.time_step is None)

    @property
    def exact_tails(self) -> bool:
        """Whether the tails are in closed form (``tails`` resolved)."""
        return self.tails == "exact" or (self.tails == "auto" and self.method == "sweep"
                                         and self.adaptive)

    @property
    def reference_dynamics_kind(self):
        """``reference_dynamics`` with its default for ``method`` resolved."""
        if self.reference_dynamics is None:
            return "system" if self.method == "min_energy" else "auto"
        return self.reference_dynamics

    @property
    def reference_dynamics_request(self):
        """What :func:`~drake_stableinv.inversion.construction.MakeReferenceDynamics` is asked
        for: :attr:`reference_dynamics_kind`, except that the default of ``"min_energy"`` is
        ``"system"`` only where it applies (outputs whose first ``r_i - 1`` derivatives are affine
        in the state), else ``"auto"`` (a nonlinear output: the mechanical or normal-form
        construction)."""
        if self.reference_dynamics is None and self.method == "min_energy":
            return "system-if-affine"
        return self.reference_dynamics_kind
