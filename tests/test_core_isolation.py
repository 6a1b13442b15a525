"""``halo_addon.core`` is pure numpy (STYLE.md, DESIGN.md): every module under it imports in a
process where ``bpy``, ``mathutils``, ``gpu`` and ``bl_*`` cannot be imported, and no file under
it names them in an import statement or a dynamic import, not even lazily inside a function."""

import sys
import ast
import os
import pathlib
import subprocess

PYTHON = sys.executable
ROOT = pathlib.Path(__file__).resolve().parents[1]
CORE = ROOT / "halo_addon" / "core"
BLENDER_MODULES = ("bpy", "mathutils", "gpu", "gpu_extras", "bgl", "blf", "bmesh", "aud", "idprop", "freestyle")

# A meta-path finder that refuses the Blender modules, installed before anything is imported.
_BLOCKER = f"""
import importlib.abc, sys
BLOCKED = {BLENDER_MODULES!r}
class _NoBlender(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        top = name.partition(".")[0]
        if top in BLOCKED or top.startswith("bl_"):
            raise ImportError(f"blocked for this test: {{name}}")
        return None
sys.meta_path.insert(0, _NoBlender())
for name in BLOCKED:
    sys.modules[name] = None  # `import bpy` raises ImportError even if already cached
"""

_IMPORT_ALL = """
import importlib, pkgutil, sys
try:
    import bpy
except ImportError:
    pass
else:
    raise SystemExit("the block failed: bpy imported")
import halo_addon
import halo_addon.core
names = sorted(m.name for m in pkgutil.walk_packages(halo_addon.core.__path__, "halo_addon.core."))
for name in names:
    importlib.import_module(name)
leaked = sorted(k for k in sys.modules if k.partition(".")[0] in BLOCKED and sys.modules[k] is not None)
assert not leaked, leaked
print("\\n".join(names))
"""


def _run(code):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([PYTHON, "-c", code], capture_output=True, text=True, cwd=str(ROOT), env=env, timeout=120)


def test_bpy_is_installed_in_this_venv():
    # The isolation test below only means something if bpy *could* be imported here.
    r = _run("import importlib.util; print(importlib.util.find_spec('bpy') is not None)")
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr


def test_every_core_module_imports_without_blender():
    r = _run(_BLOCKER + _IMPORT_ALL)
    assert r.returncode == 0, r.stderr + r.stdout
    imported = set(r.stdout.split())
    on_disk = {f"halo_addon.core.{p.stem}" for p in CORE.glob("*.py") if p.stem != "__init__"}
    assert on_disk <= imported, on_disk - imported
    assert {"halo_addon.core.beams", "halo_addon.core.cli_trace", "halo_addon.core.optics"} <= imported


def test_cli_runs_without_blender():
    code = _BLOCKER + (
        "import sys\nsys.argv = ['halo_addon', 'trace', '--aspect', '1', '--n', '1.31', '--theta-deg', '40',"
        " '--phi-deg', '10', '--json']\nfrom halo_addon.core.cli import main\nraise SystemExit(main())\n"
    )
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith('{"cross_section": ')


def _blender_imports(source, filename="<string>"):
    """Blender module names imported by ``source`` anywhere (module level or inside functions),
    by ``import``, ``from … import`` or ``importlib.import_module`` / ``__import__`` with a literal."""
    found = []

    def blender(name):
        top = (name or "").partition(".")[0]
        return top in BLENDER_MODULES or top.startswith("bl_")

    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names if blender(a.name)]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0 and blender(node.module):
                found.append((node.module, node.lineno))
        elif isinstance(node, ast.Call):
            func = node.func
            fname = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if fname in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
                if isinstance(node.args[0].value, str) and blender(node.args[0].value):
                    found.append((node.args[0].value, node.lineno))
    return found


def test_static_scan_finds_lazy_blender_imports():
    # the scanner itself must catch every form it claims to
    sample = (
        "def f():\n    import bpy\n"
        "def g():\n    from mathutils import Vector\n"
        "def h():\n    import importlib\n    importlib.import_module('gpu')\n"
        "import os, bl_ui\n"
        "x = __import__('bpy.types')\n"
        "'''import bpy in a docstring is not an import'''\n"
        "from .bpy_like import thing\n"
    )
    assert sorted(name for name, _ in _blender_imports(sample)) == sorted(["bl_ui", "bpy", "mathutils", "gpu", "bpy.types"])


def test_no_core_file_imports_blender():
    files = sorted(CORE.rglob("*.py"))
    assert len(files) > 10
    offenders = []
    for path in files:
        for name, line in _blender_imports(path.read_text(encoding="utf-8"), str(path)):
            offenders.append(f"{path.relative_to(ROOT)}:{line}: {name}")
    assert not offenders, "\n".join(offenders)


def test_package_init_imports_nothing_from_blender():
    for path in (ROOT / "halo_addon" / "__init__.py", ROOT / "halo_addon" / "__main__.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        top_level = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        names = [a.name for n in top_level if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in top_level if isinstance(n, ast.ImportFrom)]
        assert not any(n.partition(".")[0] in BLENDER_MODULES or n.startswith("blender") for n in names), (path, names)

