"""A scene file anywhere runs: the README's example scene, copied as written into a temporary
folder, runs as ``python my_scene.py`` and loads through ``python main.py my_scene.py`` from
there; a shipped scene copied into a temporary folder runs as it is. They need the project
installed in the virtual environment, as `make test` does."""
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIMEOUT = 300  # s: compiling the kernels is most of it


def readme_scene():
    """The Python block of the README's "Writing a scene" section."""
    with open(os.path.join(ROOT, "README.md")) as handle:
        text = handle.read()
    section = text[text.index("## Writing a scene"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def run(args, cwd):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}   # nothing but the installed project
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT)


def test_the_readme_scene_runs_from_any_folder(tmp_path):
    (tmp_path / "my_scene.py").write_text(readme_scene())
    done = run(["my_scene.py", "--headless", "--frames", "1", "--renderer", "null", "--out", "out"], tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out" / "stats.csv").read_text().count("\n") == 2, "a header and one frame"
    info = run([os.path.join(ROOT, "main.py"), "my_scene.py", "--info"], tmp_path)
    assert info.returncode == 0, info.stderr
    assert "scene my_scene: one line for --list" in info.stdout


def test_a_copied_shipped_scene_runs_from_any_folder(tmp_path):
    """scenes/cantilever.py copied alone into another folder runs one frame with the project's
    Python: shipped scenes need nothing beside them."""
    (tmp_path / "cantilever.py").write_text(open(os.path.join(ROOT, "scenes", "cantilever.py")).read())
    done = run(["cantilever.py", "--headless", "--frames", "1", "--renderer", "null", "--out", "out"], tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out" / "stats.csv").read_text().count("\n") == 2, "a header and one frame"
