"""Finding and loading scene files, for the command line, the tests and the benchmark alike.

A scene file is plain Python that defines ``SCENE = Scene(...)``. Loading runs it and turns
the user's mistakes (a bad field, a non-SPD C, a syntax error, a predicate that raises) into
a one-line ``UserError`` naming the file and line; a bug elsewhere stays a traceback.
"""
import ast
import glob
import os
import runpy
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES_DIR = os.path.join(ROOT, "scenes")


# Surface files trimesh reads for --mesh (hierarchy.mesh.TET_MESH_SUFFIXES are the volume ones):
# given as a scene, a mistake.
SURFACE_MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")


class UserError(Exception):
    """A mistake in a scene or on the command line: printed as one line, exit status 2."""


def scene_files(folder=SCENES_DIR):
    """The scene files in ``folder``, sorted (files starting with '_' are helpers, not scenes)."""
    return sorted(glob.glob(os.path.join(folder, "[!_]*.py")))


def scene_summary(path):
    """The first line of a scene file's docstring ('' if none), read without running the file."""
    with open(path) as handle:
        doc = ast.get_docstring(ast.parse(handle.read())) or ""
    return doc.splitlines()[0] if doc else ""


def scene_code_line(error, path):
    """(file, line) of the innermost frame of ``error``'s traceback in scene code: the scene
    file at ``path``, a file beside it or one in scenes/ (a scene it imports); None if none."""
    if isinstance(error, SyntaxError) and error.filename:
        return error.filename, error.lineno
    folders = {os.path.dirname(os.path.abspath(path)), SCENES_DIR}
    found, tb = None, error.__traceback__
    while tb is not None:
        filename = tb.tb_frame.f_code.co_filename  # "<string>" for dataclass-made __init__
        if not filename.startswith("<") and os.path.dirname(os.path.abspath(filename)) in folders:
            found = (filename, tb.tb_lineno)
        tb = tb.tb_next
    return found


def scene_mistake(error, path):
    """One line for an exception raised by scene code (its lines or a predicate it defines),
    'file:line: Type: message'; None when the exception came from elsewhere (a bug, not the user's)."""
    where = scene_code_line(error, path)
    if where is None:
        return None
    if isinstance(error, SyntaxError):
        return f"{where[0]}:{where[1]}: syntax error: {error.msg}"
    return f"{where[0]}:{where[1]}: {type(error).__name__}: {' '.join(str(error).split())}"


def load_scene(path):
    """Run a scene file and return its SCENE, turning user mistakes into one-line UserErrors."""
    # Imported here: finding and listing scenes needs none of the simulator.
    from hierarchy.mesh import TET_MESH_SUFFIXES, MeshError
    from sim.materials import MaterialError
    from sim.scene import Scene, SceneError, explain_type_error

    if not os.path.isfile(path):
        raise UserError(f"{path}: no such scene file (try: python main.py --list)")
    if os.path.splitext(path)[1].lower() in SURFACE_MESH_SUFFIXES + TET_MESH_SUFFIXES:
        raise UserError(f"{path}: this is a mesh, not a scene; use --mesh: "
                        f"python main.py scenes/mesh_drop.py --mesh {path}")
    for folder in (SCENES_DIR, ROOT):  # a scene anywhere imports the project (also when not installed)
        if folder not in sys.path:
            sys.path.insert(0, folder)
    try:
        namespace = runpy.run_path(path, run_name="scene")
    except (SceneError, MaterialError, MeshError) as error:
        where = scene_code_line(error, path)
        raise UserError(f"{where[0]}:{where[1]}: {error}" if where else f"{path}: {error}") from None
    except Exception as error:  # anything else a scene file's own code raises is the user's mistake
        explained = explain_type_error(error) if isinstance(error, TypeError) else None
        where = scene_code_line(error, path)
        if explained is not None:
            raise UserError(f"{where[0]}:{where[1]}: {explained}" if where else f"{path}: {explained}") from None
        message = scene_mistake(error, path)
        if message is None:
            raise
        raise UserError(message) from None
    scene = namespace.get("SCENE")
    if not isinstance(scene, Scene):
        raise UserError(f"{path}: defines no SCENE = Scene(...)")
    return scene
