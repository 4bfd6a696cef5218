"""Sphinx extension: the API reference pages, generated from the package itself.

At ``builder-inited`` it walks :mod:`drake_stableinv` (every module and subpackage whose dotted
name has no part starting with ``_``, as ``tests/test_docstrings.py`` does) and writes one page per
module into ``docs/api/generated/`` (git-ignored): the module's docstring, a table of its public
names (its ``__all__``, else its names without a leading underscore) with their summary lines,
and, for each name defined there (or in a private module and re-exported there), an
``autofunction`` / ``autoclass`` / ``autoexception`` / ``autodata`` entry that numpydoc renders.
A name re-exported from another public module links to the page that documents it.  A module
added to the package appears in the reference without editing any page.

Pages are rewritten only when their text changes, so incremental builds stay incremental.
"""

import importlib
import inspect
import os
import pkgutil

PACKAGE = "drake_stableinv"
OUT_DIR = os.path.join("api", "generated")


def PublicModules():
    """The package and its public submodules, in walk order (the package first).

    Returns
    -------
    list of module
    """
    root = importlib.import_module(PACKAGE)
    mods = [root]
    for info in pkgutil.walk_packages(root.__path__, PACKAGE + "."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        mods.append(importlib.import_module(info.name))
    return mods


def PublicNames(mod):
    """The public names of ``mod``: its ``__all__`` (else its names), without ``_`` names.

    Parameters
    ----------
    mod : module

    Returns
    -------
    list of str
    """
    names = getattr(mod, "__all__", None)
    if names is None:
        names = [n for n in vars(mod) if not n.startswith("_")]
    return [n for n in names if not n.startswith("_")]


def _IsTemplate(obj):
    from pydrake.systems.scalar_conversion import TemplateSystem

    return isinstance(obj, TemplateSystem)


def _DefinedIn(obj, mod):
    """Defined in ``mod``, or in a private module of the package and re-exported by ``mod`` (a
    ``TemplateSystem`` where its default instantiation is)."""
    if inspect.ismodule(obj):
        return False
    if _IsTemplate(obj):
        obj = obj[None]
    home = getattr(obj, "__module__", None) or ""
    if home == mod.__name__:
        return True
    return home.startswith(PACKAGE + ".") and any(p.startswith("_") for p in home.split("."))


def _Summary(obj):
    """The first paragraph of ``obj``'s own docstring, on one line ('' if none)."""
    if _IsTemplate(obj):
        obj = obj[None]
    if inspect.ismodule(obj) or inspect.isclass(obj) or inspect.isroutine(obj):
        doc = inspect.getdoc(obj) or ""
    else:
        doc = ""
    lines = []
    for line in doc.strip().splitlines():
        if not line.strip():
            break
        lines.append(line.strip())
    return " ".join(lines)


def _Kind(obj):
    if _IsTemplate(obj):
        return "template"
    if inspect.isclass(obj):
        return "exception" if issubclass(obj, BaseException) else "class"
    if inspect.isroutine(obj):
        return "function"
    if inspect.ismodule(obj):
        return "module"
    return "data"


def _Title(text, char="="):
    return f"{text}\n{char * len(text)}\n"


def _DocComment(modname, name):
    """The ``#:`` comment (or docstring after the assignment) of ``name`` in ``modname``, as
    a list of lines (empty if none)."""
    from sphinx.pycode import ModuleAnalyzer

    try:
        docs = ModuleAnalyzer.for_module(modname).find_attr_docs()
    except Exception:  # noqa: BLE001 - a module without source: no comments to read
        return []
    return list(docs.get(("", name), []))


def DataOrigin(modname, name, _depth=0):
    """The module whose source assigns ``name``, following ``from X import name`` chains.

    Parameters
    ----------
    modname : str
    name : str

    Returns
    -------
    str or None
        ``None`` if no module of the chain assigns it (e.g. it comes from outside the package).
    """
    import ast

    if _depth > 10 or not modname.startswith(PACKAGE):
        return None
    try:
        tree = ast.parse(inspect.getsource(importlib.import_module(modname)))
    except (OSError, TypeError):
        return None
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) else [])
        for target in targets:
            if any(isinstance(leaf, ast.Name) and leaf.id == name for leaf in ast.walk(target)):
                return modname
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                if (alias.asname or alias.name) == name:
                    return DataOrigin(node.module, alias.name, _depth + 1)
    return None


def _Private(modname):
    return any(part.startswith("_") for part in modname.split("."))


def _Key(obj, name):
    """Functions, classes and templates are themselves; data are a value under a name."""
    return id(obj) if _Kind(obj) != "data" else (id(obj), name)


def Canonical():
    """Where each public object is documented.

    Returns
    -------
    dict
        ``{key: "module.name"}`` for every public function, class, template and datum, at the
        first module (in walk order) where it is defined (a datum: assigned) or re-exported from a
        private module.  The key is ``id(obj)``, for a datum ``(id(obj), name)``.
    """
    out = {}
    for mod in PublicModules():
        names = PublicNames(mod)
        # a definition under its own name first, aliases (``PARAMETERS = X``) after it
        names.sort(key=lambda n: getattr(getattr(mod, n, None), "__name__", None) != n)
        for name in names:
            obj = getattr(mod, name, None)
            key = _Key(obj, name)
            if key in out or _Kind(obj) == "module":
                continue
            if _Kind(obj) == "data":
                origin = DataOrigin(mod.__name__, name)
                if origin is None or origin != mod.__name__ and not _Private(origin):
                    continue
            if _Kind(obj) != "data" and not _DefinedIn(obj, mod):
                continue
            out[key] = f"{mod.__name__}.{name}"
    return out


def ModulePage(mod, canonical):
    """The reStructuredText of ``mod``'s API page.

    Parameters
    ----------
    mod : module
    canonical : dict
        :func:`Canonical`'s map.

    Returns
    -------
    str
    """
    name = mod.__name__
    parts = [_Title(f"``{name}``"), f".. automodule:: {name}\n   :no-members:\n"]
    rows, entries = [], []
    children = _Children(mod)
    for attr in PublicNames(mod):
        obj = getattr(mod, attr, None)
        if obj is None:
            continue
        kind = _Kind(obj)
        if kind == "module" and obj.__name__ in children:
            continue  # listed under "Modules"
        if kind == "module":
            target = f":py:mod:`{attr} <{obj.__name__}>`"
            rows.append((target, _Summary(obj)))
            continue
        home = canonical.get(_Key(obj, attr))
        here = home == f"{name}.{attr}"
        ref = f"{name}.{attr}" if here else home
        role = {"class": "class", "exception": "exc", "function": "func"}.get(kind, "data")
        if ref is None:  # a foreign object (e.g. a Drake class) re-exported: no page of ours
            home = getattr(obj, "__module__", None)
            rows.append((f"``{attr}``", f"re-exported from ``{home}``" if home else "re-exported"))
            continue
        label = f":py:{role}:`{attr} <{ref}>`"
        summary = _Summary(obj)
        if not here:
            where = ref.rsplit(".", 1)[0]
            summary = (summary + " " if summary else "") + f"(from :py:mod:`{where}`)"
        rows.append((label, summary))
        if here:
            entries.append(_Entry(mod, attr, obj, kind))
    if rows:
        parts.append(_Title("Public names", "-"))
        parts.append(".. list-table::\n   :widths: 30 70\n")
        for label, summary in rows:
            parts.append(f"   * - {label}\n     - {summary or ' '}")
        parts.append("")
    if children:
        parts.append(_Title("Modules", "-"))
        parts.append(".. toctree::\n   :maxdepth: 1\n")
        parts.extend(f"   {child.rsplit('.', 1)[1]} <{child}>" for child in children)
        parts.append("")
    if entries:
        parts.append(_Title("Reference", "-"))
        parts.extend(entries)
    return "\n".join(parts) + "\n"


def _Children(mod):
    """The public submodules and subpackages directly below a package."""
    if not hasattr(mod, "__path__"):
        return []
    return [f"{mod.__name__}.{info.name}" for info in pkgutil.iter_modules(mod.__path__)
            if not info.name.startswith("_")]


def _IsInstantiation(cls):
    """A class made by a ``TemplateSystem`` (it has the template's ``_construct``)."""
    return inspect.isclass(cls) and "_construct" in vars(cls) and any(
        (getattr(b, "__module__", "") or "").startswith("pydrake") for b in cls.__mro__[1:])


def _ConstructSignature(cls):
    """``(params=...)``: the signature of ``cls._construct`` without ``self`` and ``converter``."""
    sig = inspect.signature(vars(cls)["_construct"])
    params = [p for p in sig.parameters.values() if p.name not in ("self", "converter")]
    return str(sig.replace(parameters=params))


def _Entry(mod, attr, obj, kind):
    full = f"{mod.__name__}.{attr}"
    if kind == "template":
        default = [n for n in PublicNames(mod) if getattr(mod, n, None) is obj[None]]
        what = f":py:class:`{default[0]}`" if default else f"``{attr}[None]``"
        return (f".. py:data:: {attr}\n   :module: {mod.__name__}\n\n"
                f"   The scalar-type template (a pydrake ``TemplateSystem``) of {what}: "
                f"``{attr}[T]`` for ``T`` in ``float``, ``AutoDiffXd``, ``Expression``; "
                f"``{attr}[None]`` is the ``float`` instantiation.\n")
    if kind == "class" and _IsInstantiation(obj):
        # pydrake names an instantiation ``Name_𝓣float𝓤``: autodoc would call it an alias and
        # drop its docstring.  The docs process gives it its public name (a label only).
        obj.__name__ = obj.__qualname__ = attr
        return (f".. autoclass:: {full}{_ConstructSignature(obj)}\n   :members:\n"
                f"   :show-inheritance:\n")
    if kind == "class":
        return f".. autoclass:: {full}\n   :members:\n   :show-inheritance:\n"
    if kind == "exception":
        return f".. autoexception:: {full}\n   :members:\n   :show-inheritance:\n"
    if kind == "function":
        return f".. autofunction:: {full}\n"
    text = repr(obj)
    head = f".. py:data:: {attr}\n   :module: {mod.__name__}\n"
    if len(text) > 200 or "\n" in text:
        head += f"   :type: {type(obj).__name__}\n"
    else:
        head += f"   :value: {text}\n"
    comment = _DocComment(DataOrigin(mod.__name__, attr) or mod.__name__, attr)
    if comment:
        head += "\n" + "".join(f"   {line}\n" if line.strip() else "\n" for line in comment)
    return head


def WriteAtomically(path, text):
    """Write ``text`` to ``path`` through a temporary file and a rename, so that a build running
    at the same time (two test workers) reads either the old or the new file, never a part.

    Parameters
    ----------
    path : str
    text : str
    """
    import tempfile

    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), prefix=".tmp-", suffix=".part")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def WritePages(srcdir):
    """Write the API pages under ``srcdir/api/generated`` (only those whose text changed).

    Parameters
    ----------
    srcdir : str
        The Sphinx source directory.

    Returns
    -------
    list of str
        The module names that have a page.
    """
    out_dir = os.path.join(srcdir, OUT_DIR)
    os.makedirs(out_dir, exist_ok=True)
    canonical = Canonical()
    written = set()
    for mod in PublicModules():
        path = os.path.join(out_dir, mod.__name__ + ".rst")
        text = ModulePage(mod, canonical)
        written.add(os.path.basename(path))
        old = None
        if os.path.exists(path):
            with open(path, encoding="utf-8") as f:
                old = f.read()
        if old != text:
            WriteAtomically(path, text)
    for stale in set(os.listdir(out_dir)) - written:  # a module that was removed or renamed
        if stale.endswith(".rst"):
            try:
                os.remove(os.path.join(out_dir, stale))
            except FileNotFoundError:  # another build removed it
                pass
    return sorted(n[:-4] for n in written)


def SystemDiagramHtml(spec):
    """The HTML block diagram of a ``.. pydrake_system::`` YAML (as Drake's own docs draw it).

    Parameters
    ----------
    spec : dict
        ``name`` and the optional lists ``input_ports`` and ``output_ports``.

    Returns
    -------
    str
    """
    from html import escape

    def ports(names, left):
        rows = "".join(
            f'<tr><td align="{"right" if left else "left"}" style="padding:5px 0">'
            f'{escape(str(n)) + " &rarr;" if left else "&rarr; " + escape(str(n))}</td></tr>'
            for n in names or [])
        return (f'<td style="vertical-align:middle"><table cellspacing="0" cellpadding="0">'
                f"{rows}</table></td>")

    return ('<table class="pydrake-system" align="center" cellpadding="0" cellspacing="0">'
            '<tr align="center">' + ports(spec.get("input_ports"), True) +
            '<td align="center" style="border:solid 1px;padding:0 20px;vertical-align:middle;'
            'background:#f0f0f0;color:#000">' + escape(str(spec.get("name", ""))) + "</td>" +
            ports(spec.get("output_ports"), False) + "</tr></table>")


def _PydrakeSystemDirective():
    """``.. pydrake_system::`` (Drake's directive for a system's ports in a docstring)."""
    import yaml
    from docutils import nodes
    from docutils.parsers.rst import Directive

    class PydrakeSystem(Directive):
        has_content = True

        def run(self):
            try:
                spec = yaml.safe_load("\n".join(self.content))
            except yaml.YAMLError as e:
                raise self.error(f"pydrake_system: not YAML: {e}") from None
            if not isinstance(spec, dict) or "name" not in spec:
                raise self.error("pydrake_system: needs a YAML mapping with 'name'")
            unknown = set(spec) - {"name", "input_ports", "output_ports"}
            if unknown:
                raise self.error(f"pydrake_system: unknown keys {sorted(unknown)}")
            return [nodes.raw("", SystemDiagramHtml(spec), format="html")]

    return PydrakeSystem


def Aliases(canonical):
    """Every public name under which a documented object is reachable, mapped to its entry.

    Parameters
    ----------
    canonical : dict
        :func:`Canonical`'s map.

    Returns
    -------
    dict
        ``{"module.name": "home.module.name"}`` for every public name of every public module
        (re-exports included), plus ``{"name": entry}`` for each short name that only one
        documented object has.
    """
    out, short = {}, {}
    for mod in PublicModules():
        for name in PublicNames(mod):
            obj = getattr(mod, name, None)
            home = canonical.get(_Key(obj, name))
            if home is not None:
                out[f"{mod.__name__}.{name}"] = home
    for home in set(out.values()):
        short.setdefault(home.rsplit(".", 1)[1], set()).add(home)
    out.update({name: next(iter(homes)) for name, homes in short.items() if len(homes) == 1})
    return out


_ALIASES = {}


def ResolveAlias(target, module, aliases):
    """The documented full name that a cross-reference ``target`` written in ``module`` means.

    ``Foo`` in ``drake_stableinv.simulation`` means ``drake_stableinv.Foo`` if the package
    re-exports it, else the one documented object named ``Foo``; ``Foo.Method`` maps ``Foo``.

    Parameters
    ----------
    target : str
    module : str or None
    aliases : dict
        :func:`Aliases`'s map.

    Returns
    -------
    str or None
    """
    scopes = []
    while module:
        scopes.append(module)
        module = module.rpartition(".")[0]
    for scope in scopes + [""]:
        full = f"{scope}.{target}" if scope else target
        names = full.split(".")
        for k in range(len(names), 0, -1):
            head = ".".join(names[:k])
            if head in aliases:
                return ".".join([aliases[head]] + names[k:])
    return None


def _OnMissingReference(app, env, node, contnode):
    if node.get("refdomain") != "py" or not _ALIASES:
        return None
    target = ResolveAlias(node["reftarget"], node.get("py:module"), _ALIASES)
    if target is None or target == node["reftarget"]:
        return None
    return env.get_domain("py").resolve_xref(env, node.get("refdoc", ""), app.builder,
                                             node["reftype"], target, node, contnode)


def _OnBuilderInited(app):
    WritePages(app.srcdir)
    _ALIASES.clear()
    _ALIASES.update(Aliases(Canonical()))


def setup(app):
    app.add_directive("pydrake_system", _PydrakeSystemDirective())
    app.connect("builder-inited", _OnBuilderInited)
    app.connect("missing-reference", _OnMissingReference)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
