"""Nonsense options and recipe values, and output places that cannot be used: each is refused before any
work in one sentence that names it (exit 2, no Traceback), never run into an empty "finalized" dataset or
a batch of failed objects."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from pydantic import BaseModel
from typer.testing import CliRunner

from deformgrasp.app.cli import app
from deformgrasp.app.recipe import RecipeError, load_recipe, recipe_model
from deformgrasp.app.wiring import run_recipe

BOX = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
       "f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n")


def _cli(*args: str):
    res = CliRunner().invoke(app, list(args))
    text = res.output
    assert "Traceback" not in text and (res.exception is None or isinstance(res.exception, SystemExit)), \
        f"{args}: {res.exception!r}\n{text}"
    return res.exit_code, text.strip()


def _one_sentence(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), text
    return lines[0]


@pytest.fixture()
def source(tmp_path) -> Path:
    d = tmp_path / "src"
    d.mkdir()
    for name in ("a.obj", "b.obj"):
        (d / name).write_text(BOX)
    return d


@pytest.mark.parametrize("args, says", [
    (["--limit", "-1"], "--limit must be at least 1, got -1"),
    (["--limit", "0"], "--limit must be at least 1, got 0"),
    (["--chunk-size", "-1"], "--chunk-size must be at least 1, got -1"),
    (["--chunk-size", "0"], "--chunk-size must be at least 1, got 0"),
    (["--workers", "0"], "--workers must be at least 1"),
    (["--num-shards", "0"], "--num-shards must be at least 1"),
    (["--set", "run.timeout_s=.inf"], "run.timeout_s: Input should be a finite number"),
    (["--set", "render.light_color=[.nan,.nan,.nan]"], "stages.render.light_color.0: Input should be a finite number"),
    (["--set", "render.light_color=[2,1,1]"], "stages.render.light_color.0"),
    (["--set", "collision.max_convex_hull=0"], "max_convex_hull must be -1 (no cap) or at least 1"),
    (["--set", "watertight.size_rules={mug: -0.1}"], "stages.watertight.size_rules.mug"),
    (["--set", "grasp_sim.top_k=0", "--set", "grasp_sim.num_spread=0"],
     "stages.grasp_sim: top_k and num_spread are both 0"),
])
def test_nonsense_run_options_are_refused_before_any_work(tmp_path, source, args, says):
    out = tmp_path / "ds"
    code, text = _cli("run", "--source", f"dir:{source}", "--stages", "ingest", "--out", str(out), "--no-progress", *args)
    assert code == 2, text
    assert says in _one_sentence(text)
    assert not (out / "objects").exists()  # nothing was run


@pytest.mark.parametrize("bad", [-1, 0])
def test_run_recipe_from_python_refuses_a_chunk_size_below_one_naming_it(tmp_path, source, bad):
    # -1 cut no chunks and finalized an empty dataset; 0 silently became the recipe's chunk size
    out = tmp_path / "ds"
    with pytest.raises(ValueError, match=rf"^chunk_size must be at least 1, got {bad}$"):
        run_recipe(out, load_recipe(source=f"dir:{source}"), stages=["ingest"], chunk_size=bad)
    assert not out.exists()  # refused before any work


def test_grasp_sim_may_leave_out_either_its_top_k_or_its_spread_grasps():
    for key in ("top_k", "num_spread"):
        assert getattr(load_recipe(overrides=[f"grasp_sim.{key}=0"]).stages.grasp_sim, key) == 0


def _poisoned(value, bad: float):
    """`value` (a field's default, as JSON) with its first number replaced by `bad`."""
    if value is None or isinstance(value, (int, float)) and not isinstance(value, bool):
        return bad
    if isinstance(value, (list, tuple)):
        return [_poisoned(value[0], bad), *value[1:]]
    if isinstance(value, dict):
        k = next(iter(value))
        return {**value, k: _poisoned(value[k], bad)}
    raise AssertionError(f"no number in {value!r}")


def _float_fields(model: type[BaseModel], data: dict, prefix: str = ""):
    """(dotted key, default as JSON) of every field whose type holds a float, at any depth of the recipe."""
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _float_fields(ann, data[name], f"{prefix}{name}.")
        elif "float" in repr(ann):
            yield f"{prefix}{name}", data[name]


FLOAT_FIELDS = list(_float_fields(recipe_model(), recipe_model()().model_dump(mode="json")))


def test_the_walk_finds_the_float_fields_of_every_stage():
    keys = {k for k, _ in FLOAT_FIELDS}
    assert {"run.timeout_s", "stages.render.light_color", "stages.watertight.size_rules",
            "stages.grasp_sim.tug_directions", "splits.train"} <= keys
    assert len({k.split(".")[1] for k in keys if k.startswith("stages.")}) >= 8  # the stages with floats
    assert len(keys) > 60


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_every_float_parameter_refuses_nan_and_infinity_naming_its_key(bad):
    accepted = []
    for key, default in FLOAT_FIELDS:
        value = yaml.safe_dump(_poisoned(default, bad), default_flow_style=True, width=10**6).strip()
        value = value[:-3].strip() if value.endswith("...") else value
        try:
            load_recipe(overrides=[f"{key}={value}"])
        except RecipeError as e:
            assert key in str(e) and "\n" not in str(e), (key, str(e))
        else:
            accepted.append(f"{key}={value}")
    assert not accepted, f"accepted: {accepted}"


def _int_fields(model: type[BaseModel], data: dict, prefix: str = ""):
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _int_fields(ann, data[name], f"{prefix}{name}.")
        elif "int" in repr(ann) and "float" not in repr(ann):
            yield f"{prefix}{name}", data[name]


# The integers for which a negative value means something: any seed; -1 hull cap is "no cap".
NEGATIVE_MEANS = {"seed": None, "stages.collision.max_convex_hull": -1}


def test_every_count_refuses_negative_values_naming_its_key():
    fields = list(_int_fields(recipe_model(), recipe_model()().model_dump(mode="json")))
    assert len(fields) > 30
    accepted = []
    for key, default in fields:
        for bad in (-1, -2):
            if key in NEGATIVE_MEANS and NEGATIVE_MEANS[key] in (None, bad):
                continue
            value = yaml.safe_dump(_poisoned(default, bad), default_flow_style=True).strip()
            value = value[:-3].strip() if value.endswith("...") else value
            try:
                load_recipe(overrides=[f"{key}={value}"])
            except RecipeError as e:
                assert key in str(e), (key, str(e))
            else:
                accepted.append(f"{key}={value}")
    assert not accepted, f"accepted: {accepted}"


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc (Linux)")
def test_an_output_folder_that_cannot_be_written_is_one_sentence(tmp_path, source):
    # The tests may run as root, whom chmod does not stop: /proc refuses everyone, and a file stands
    # where the folder must go.
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    for out in ("/proc/deformgrasp-test", str(a_file / "ds")):
        code, text = _cli("run", "--source", f"dir:{source}", "--stages", "ingest", "--out", out, "--no-progress")
        assert code == 2 and f"cannot write to {out}" in _one_sentence(text), text
    code, text = _cli("recipe", "--out", "/proc/deformgrasp-test/recipe.yaml")
    assert code == 2 and "cannot write to" in _one_sentence(text), text


def test_an_error_that_names_something_in_brackets_reaches_the_user_whole(tmp_path):
    # rich reads `[word]` as a markup tag: printed as markup, each of these lost its brackets' text
    folder = tmp_path / "ds[old]"
    code, text = _cli("status", "--out", str(folder))
    assert code == 2 and _one_sentence(text).endswith(f"no output folder at {folder}"), text
    code, text = _cli("recipe", "--set", "stages[grasps].x=1")
    assert code == 2 and _one_sentence(text).endswith("stages[grasps]: unknown key"), text
    code, text = _cli("recipe", "--set", "grasps.friction=high", "--set", "grasps.num_grasps=x")
    assert code == 2 and _one_sentence(text).endswith("[and 1 more]"), text


@pytest.mark.parametrize("command", [["errors"], ["status"], ["validate"], ["show", "some-object"]])
def test_commands_on_a_missing_folder_say_so(tmp_path, command):
    code, text = _cli(*command, "--out", str(tmp_path / "nowhere"))
    assert code == 2 and f"no output folder at {tmp_path / 'nowhere'}" in _one_sentence(text), text
