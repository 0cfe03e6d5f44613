"""The mapper, its kernels and the pipeline take the sensor they map for: no PB9-01 fallback."""

import ast
from pathlib import Path

import pytest

import irmap_gui
from irmap_gui.core.mapper import Mapper
from irmap_gui.core.spec import PB9_01
from irmap_gui.pipeline import Pipeline
from irmap_gui.pipeline.pose_stage import PoseStage, stage_tracker_settings

PACKAGE = Path(irmap_gui.__file__).parent


def test_mapper_and_pipeline_refuse_to_guess_the_sensor(tmp_path):
    with pytest.raises(TypeError, match="spec"):
        Mapper()
    with pytest.raises(TypeError, match="spec"):
        Pipeline(recordings_dir=tmp_path)
    with pytest.raises(TypeError, match="spec"):
        stage_tracker_settings()
    # the spec is a keyword: a third positional argument is refused
    with pytest.raises(TypeError):
        Mapper(None, None, PB9_01)
    assert Mapper(spec=PB9_01).spec is PB9_01
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path)
    try:
        assert p.spec is PB9_01
    finally:
        p.close()


def test_pose_stage_needs_the_sensor():
    from irmap_gui.core.settings import MapperSettings

    with pytest.raises(TypeError):
        PoseStage(MapperSettings(), has_odometry=True)


def _names_imported(path: Path) -> set:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.Attribute) and node.attr == "PB9_01":
            names.add("PB9_01")  # spec.PB9_01 through a module import
    return names


def test_no_pb9_01_constant_in_the_mapper_and_its_kernels():
    files = [PACKAGE / "core" / "mapper.py", *sorted((PACKAGE / "core" / "kernels").glob("*.py"))]
    assert len(files) > 2
    offenders = [str(f.relative_to(PACKAGE)) for f in files if "PB9_01" in _names_imported(f)]
    assert offenders == []


def test_the_scan_finds_an_import_when_there_is_one(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from irmap_gui.core.spec import PB9_01\n    return PB9_01\n")
    assert "PB9_01" in _names_imported(f)
    f.write_text("from irmap_gui.core import spec\nx = spec.PB9_01\n")
    assert "PB9_01" in _names_imported(f)
