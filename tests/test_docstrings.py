"""API reference: every public name of :mod:`drake_stableinv` has a numpydoc docstring.

Walks every module of the package (private modules ``_*`` skipped) and checks, for each public
function and class defined there (the module's ``__all__`` if it has one, else its names without a
leading ``_``), for each public method, classmethod and staticmethod a class defines itself, and
for each ``TemplateSystem`` and its default instantiation:

- a summary line: the docstring starts with a non-empty line of text;
- a ``Parameters`` section that documents every parameter of the signature (``self`` / ``cls``
  excepted; ``*args`` / ``**kwargs`` documented as ``*args`` / ``**kwargs`` or by their bare
  names) and no parameter that the signature does not have.  A dataclass's fields may instead be
  documented in its ``Attributes`` section (they are its attributes and its constructor's
  parameters); a ``TemplateSystem`` class documents the parameters of its ``_construct`` (minus
  Drake's ``converter``);
- properties: a summary line.

Skipped: names starting with ``_``; methods inherited from a base class (checked where they are
defined) and overrides of a method of a Drake base class (``DoCalcTimeDerivatives`` ...: Drake
documents them); names imported from another module (checked at their definition).

Modules being edited by other engineers while this test was written have their still
undocumented names in :data:`ALLOWED_UNDOCUMENTED`; the allow-list must not go stale (an entry that
passes is an error, so the list only shrinks).
"""

import dataclasses
import importlib
import inspect
import pkgutil
import re

import pytest

import drake_stableinv

# Public names still undocumented, "module:qualname" -> why it fails (for the person who fixes
# it).  Empty: every public name is documented (the inversion/{nonlinear, reference_dynamics,
# sweep, min_energy, api, result}.py entries were documented on 2026-12-12).  Add an entry only
# for a module being edited by someone else, and delete it once the name is documented.
ALLOWED_UNDOCUMENTED = {}

_SECTION_RE = re.compile(r"^(?P<indent>[ \t]*)(?P<title>[A-Z][A-Za-z ]+)\n(?P=indent)-{3,}[ \t]*$",
                         re.M)
_DRAKE_PREFIX = "pydrake"


def _Modules():
    mods = [drake_stableinv]
    for info in pkgutil.walk_packages(drake_stableinv.__path__, "drake_stableinv."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        mods.append(importlib.import_module(info.name))
    return mods


def _PublicNames(mod):
    names = getattr(mod, "__all__", None)
    if names is None:
        names = [n for n in vars(mod) if not n.startswith("_")]
    return [n for n in names if not n.startswith("_")]


def _IsTemplate(obj):
    from pydrake.systems.scalar_conversion import TemplateSystem

    return isinstance(obj, TemplateSystem)


def _DefinedIn(obj, mod):
    """Defined in ``mod``, or in a private module of the package and re-exported by ``mod``
    (then documented under the public name)."""
    home = getattr(obj, "__module__", None) or ""
    if home == mod.__name__:
        return True
    return home.startswith("drake_stableinv.") and any(p.startswith("_") for p in home.split("."))


def _Sections(doc: str) -> dict:
    """``{title: body}`` of the numpydoc sections of a cleaned docstring."""
    out = {}
    matches = list(_SECTION_RE.finditer(doc))
    for k, m in enumerate(matches):
        end = matches[k + 1].start() if k + 1 < len(matches) else len(doc)
        out[m.group("title").strip()] = doc[m.end():end]
    return out


def _DocumentedNames(body: str) -> set:
    """Names of a ``Parameters``-style section: the unindented ``name[, name] [: type]`` lines."""
    lines = [ln for ln in body.splitlines() if ln.strip()]
    if not lines:
        return set()
    base = min(len(ln) - len(ln.lstrip()) for ln in lines)
    names = set()
    for ln in lines:
        if len(ln) - len(ln.lstrip()) != base:
            continue
        head = ln.strip().split(" : ", 1)[0].rstrip(":").strip()
        for name in head.split(","):
            name = name.strip()
            if name:
                names.add(name)
    return names


def _Problems(doc, params, allow_attributes=False):
    """What is wrong with ``doc`` for a callable taking ``params`` (inspect.Parameter list)."""
    if not doc or not doc.strip():
        return ["no docstring"]
    doc = inspect.cleandoc(doc)
    problems = []
    if not doc.splitlines()[0].strip():
        problems.append("no summary line")
    params = [p for p in params if p.name not in ("self", "cls")]
    if not params and "Parameters" not in _Sections(doc):
        return problems
    sections = _Sections(doc)
    documented = set()
    for title in ("Parameters", "Other Parameters") + (("Attributes",) if allow_attributes
                                                        else ()):
        if title in sections:
            documented |= _DocumentedNames(sections[title])
    if not documented and "Parameters" not in sections:
        problems.append("no Parameters section for " + ", ".join(p.name for p in params))
        return problems
    wanted = set()
    for p in params:
        if p.kind == p.VAR_POSITIONAL:
            ok = {f"*{p.name}", p.name} & documented
        elif p.kind == p.VAR_KEYWORD:
            ok = {f"**{p.name}", p.name} & documented
        else:
            ok = p.name in documented
        wanted |= {p.name, f"*{p.name}", f"**{p.name}"}
        if not ok:
            problems.append(f"parameter {p.name!r} not documented")
    if "Parameters" in sections:
        extra = _DocumentedNames(sections["Parameters"]) - wanted
        if extra:
            problems.append(f"documents {sorted(extra)}, not in the signature")
    return problems


def _Signature(obj):
    try:
        return list(inspect.signature(obj).parameters.values())
    except (TypeError, ValueError):
        return []


def _DerivesFromDrake(cls):
    return any((getattr(b, "__module__", "") or "").startswith(_DRAKE_PREFIX)
               for b in cls.__mro__[1:])


def _OverridesDrake(cls, name):
    """A method of a Drake base class, or a ``Do*`` virtual of a Drake ``System`` (pybind11 does
    not expose the protected virtuals as attributes of the base)."""
    if not _DerivesFromDrake(cls):
        return False
    if re.match(r"Do[A-Z]", name):
        return True
    return any((getattr(b, "__module__", "") or "").startswith(_DRAKE_PREFIX) and hasattr(b, name)
               for b in cls.__mro__[1:])


def _CheckClass(cls, key, out):
    if _DerivesFromDrake(cls) and "_construct" in vars(cls):  # a TemplateSystem instantiation
        params = [p for p in _Signature(vars(cls)["_construct"]) if p.name != "converter"]
        out[key] = _Problems(cls.__doc__, params)
    elif dataclasses.is_dataclass(cls):
        params = [p for p in _Signature(cls)]
        out[key] = _Problems(cls.__doc__, params, allow_attributes=True)
    elif getattr(cls, "_is_protocol", False):  # typing.Protocol: no constructor
        out[key] = _Problems(cls.__doc__, [])
    else:
        init = vars(cls).get("__init__")
        params = _Signature(init) if init is not None else []
        if issubclass(cls, BaseException) and init is None:
            params = []
        out[key] = _Problems(cls.__doc__, params)
    for name, attr in vars(cls).items():
        if name.startswith("_") or _OverridesDrake(cls, name):
            continue
        mkey = f"{key}.{name}"
        if isinstance(attr, (classmethod, staticmethod)):
            out[mkey] = _Problems(attr.__func__.__doc__, _Signature(attr.__func__))
        elif isinstance(attr, property):
            out[mkey] = _Problems(attr.__doc__, [])
        elif hasattr(attr, "func") and type(attr).__name__ == "cached_property":
            out[mkey] = _Problems(attr.__doc__, [])
        elif inspect.isfunction(attr):
            out[mkey] = _Problems(attr.__doc__, _Signature(attr))


def CollectProblems() -> dict:
    """``{"module:qualname": [problem, ...]}`` for every checked public name."""
    out = {}
    seen = set()
    for mod in _Modules():
        names = _PublicNames(mod)
        # a definition under its own name first, aliases (``PARAMETERS = X``) after it
        names.sort(key=lambda n: getattr(getattr(mod, n, None), "__name__", None) != n)
        for name in names:
            obj = getattr(mod, name, None)
            key = f"{mod.__name__}:{name}"
            if _IsTemplate(obj):
                # pydrake resets a TemplateSystem's __doc__; its documentation is the docstring
                # of the instantiation class (``Impl``), checked through the default one.
                obj = obj[None]
                key = f"{mod.__name__}:{name}[None]"
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                continue
            if not _DefinedIn(obj, mod) or id(obj) in seen:
                continue
            seen.add(id(obj))
            if inspect.isclass(obj):
                _CheckClass(obj, key, out)
            else:
                out[key] = _Problems(obj.__doc__, _Signature(obj))
    return out


@pytest.fixture(scope="module")
def problems():
    return CollectProblems()


def test_the_walk_finds_the_api(problems):
    # A few names that must be checked (guards against a walk that silently checks nothing).
    for key in ("drake_stableinv.inversion.api:ComputeStableInverse",
                "drake_stableinv.inversion.analysis:AnalyzeZeroDynamics",
                "drake_stableinv.chapters.ch6:ThesisTables",
                "drake_stableinv.chapters.ch6:TwoLinkGains.PdGains",
                "drake_stableinv.robots.flexible_arm:FlexibleArmParams",
                "drake_stableinv.visualization:AnimateArm"):
        assert key in problems, key
    assert len(problems) > 300


def test_every_public_name_has_a_numpydoc_docstring(problems):
    bad = {k: v for k, v in problems.items() if v and k not in ALLOWED_UNDOCUMENTED}
    report = "\n".join(f"{k}: {'; '.join(v)}" for k, v in sorted(bad.items()))
    assert not bad, f"{len(bad)} public names lack numpydoc docstrings:\n{report}"


def test_the_allow_list_is_not_stale(problems):
    stale = sorted(k for k in ALLOWED_UNDOCUMENTED if not problems.get(k, ["missing"]))
    missing = sorted(k for k in ALLOWED_UNDOCUMENTED if k not in problems)
    assert not stale, f"documented now, delete from ALLOWED_UNDOCUMENTED: {stale}"
    assert not missing, f"no such public name, delete from ALLOWED_UNDOCUMENTED: {missing}"


def test_the_checker_catches_what_it_should():
    def good(a, b, *args, c=1, **kwargs):
        """Summary.

        Parameters
        ----------
        a, b : float
            Two numbers [m].
        *args : float
        c : int
        **kwargs : dict
        """

    def missing(a, b):
        """Summary.

        Parameters
        ----------
        a : float
        """

    def stale(a):
        """Summary.

        Parameters
        ----------
        a : float
        z : float
        """

    def no_section(a):
        """Summary only."""

    assert _Problems(good.__doc__, _Signature(good)) == []
    assert _Problems(missing.__doc__, _Signature(missing)) == ["parameter 'b' not documented"]
    assert _Problems(stale.__doc__, _Signature(stale)) == ["documents ['z'], not in the signature"]
    assert _Problems(no_section.__doc__, _Signature(no_section)) == [
        "no Parameters section for a"]
    assert _Problems(None, []) == ["no docstring"]
    assert _Problems("\n\n   Summary after a blank line.", []) == []  # cleandoc strips it


def test_the_checker_walks_classes():
    from pydrake.systems.framework import LeafSystem

    @dataclasses.dataclass
    class Fields:
        """Summary.

        Attributes
        ----------
        a : float
            [m].
        """

        a: float
        b: int = 0

        def Method(self, x):
            """Summary.

            Parameters
            ----------
            x : float
            """

        def NoDoc(self):
            pass

        def _Private(self, y):
            pass

    class System(LeafSystem):
        """A system.

        Parameters
        ----------
        size : int
        """

        def __init__(self, size):
            super().__init__()

        def DoCalcTimeDerivatives(self, context, derivatives):  # Drake's virtual: skipped
            pass

        def get_u_input_port(self):
            pass

    out = {}
    _CheckClass(Fields, "Fields", out)
    assert out == {"Fields": ["parameter 'b' not documented"], "Fields.Method": [],
                   "Fields.NoDoc": ["no docstring"]}
    out = {}
    _CheckClass(System, "System", out)
    assert out == {"System": [], "System.get_u_input_port": ["no docstring"]}
