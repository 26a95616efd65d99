"""The eme-nav command on a shipped house, the real (collision) aws_small_house and small analytic rooms;
its help, its deprecated spellings and every command line the docs show."""

from __future__ import annotations

import argparse
import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from eme_nav.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
HOUSE = "scenes/test/test_000"  # shipped: 6,440 triangles, one storey
TRAIN_HOUSE = "scenes/train/train_000"


def run(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "error" not in err
    return out


def _subcommands(parser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*prefix, name), sub
                yield from _subcommands(sub, (*prefix, name))


def _options(parser) -> dict[str, argparse.Action]:
    return {s: a for a in parser._actions for s in a.option_strings}


# ----------------------------------------------------------------------------- scene info, topdown, render


def test_scene_info_text_says_what_the_json_says(capsys):
    info = json.loads(run(capsys, ["scene", "info", HOUSE, "--json"]))
    assert info["triangles"] == 6440 and len(info["storeys"]) == 1  # the shipped file (generate --check pins it)
    text = run(capsys, ["scene", "info", HOUSE]).splitlines()
    s = info["storeys"][0]
    expected = [
        f"scene       {info['path']}",
        "triangles   6,440",
        f"bounds      {info['bounds_min']} .. {info['bounds_max']} m",
        "up axis     z    unit scale 1",
        f"objects     {info['objects']} in {info['categories']} categories    textures {info['textures']}",
        f"storey 0    floor z={s['floor_height']} m, navigable {s['navigable_m2']} m² "
        f"(largest connected {s['largest_component_m2']} m²)",
        f"navigable   {info['navigable_m2']} m² in all",
        *(f"note        {n}" for n in info["notes"]),
    ]
    assert text[: len(expected)] == expected
    assert len(text) == len(expected) + 1 and text[-1].startswith("timing      load ")
    assert 100 < info["navigable_m2"] < 17.5 * 9 and s["largest_component_m2"] <= s["navigable_m2"]
    assert info["objects"] > 10 and info["categories"] > 5 and info["textures"] > 0


def test_scene_info_json_of_a_real_scan(capsys, aws_collision):
    info = json.loads(run(capsys, ["scene", "info", str(aws_collision), "--json"]))
    assert info["triangles"] == 4131
    np.testing.assert_allclose(info["bounds_min"], [-9.5, -5.7, -0.04], atol=0.01)
    np.testing.assert_allclose(info["bounds_max"], [9.5, 5.7, 3.0], atol=0.01)
    assert info["up_axis"] == "z" and info["unit_scale"] == 1.0
    assert len(info["storeys"]) == 1
    s = info["storeys"][0]
    assert abs(s["floor_height"]) < 0.1
    assert 50 < info["navigable_m2"] < 19 * 11.4
    assert s["navigable_m2"] == pytest.approx(info["navigable_m2"], abs=0.05)
    assert s["largest_component_m2"] <= s["navigable_m2"] + 1e-6
    assert info["objects"] > 10 and info["categories"] > 5
    assert isinstance(info["notes"], list) and any("up axis" in n for n in info["notes"])


def test_scene_info_reports_detected_units(tmp_path, capsys):
    import trimesh

    # a 6 x 4 x 3 m room with thick walls and slab, written in millimetres and Y-up
    parts = [trimesh.creation.box((6.4, 4.4, 0.2), transform=trimesh.transformations.translation_matrix((3, 2, -0.1)))]
    for cx, cy, ex, ey in [(-0.1, 2, 0.2, 4.4), (6.1, 2, 0.2, 4.4), (3, -0.1, 6.4, 0.2), (3, 4.1, 6.4, 0.2)]:
        parts.append(
            trimesh.creation.box((ex, ey, 3.0), transform=trimesh.transformations.translation_matrix((cx, cy, 1.5)))
        )
    parts.append(
        trimesh.creation.box((6.4, 4.4, 0.2), transform=trimesh.transformations.translation_matrix((3, 2, 3.1)))
    )
    room = trimesh.util.concatenate(parts)
    room.apply_transform(np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float))
    room.apply_scale(1000.0)
    path = tmp_path / "room_mm_yup.glb"
    room.export(path)
    info = json.loads(run(capsys, ["scene", "info", str(path), "--json"]))
    assert info["up_axis"] == "y" and info["unit_scale"] == pytest.approx(0.001)
    np.testing.assert_allclose(info["bounds_min"], [-0.2, -0.2, -0.2], atol=1e-3)
    np.testing.assert_allclose(info["bounds_max"], [6.2, 4.2, 3.2], atol=1e-3)
    assert any("millimetres" in n for n in info["notes"])
    assert 10 < info["navigable_m2"] < 24


@pytest.mark.parametrize("closed", [True, False])
def test_scene_info_zero_thickness_room(tmp_path, capsys, closed):
    """A box room of bare quads (all floor at one height) — once hung the navigable-map builder."""
    from conftest import box_room, quad

    mesh = box_room() if closed else quad([(0, 0, 0), (6, 0, 0), (6, 4, 0), (0, 4, 0)])
    path = tmp_path / "room.ply"
    mesh.export(path)
    info = json.loads(run(capsys, ["scene", "info", str(path), "--json", "--up", "z", "--scale", "1"]))
    assert len(info["storeys"]) == 1
    assert 15 < info["navigable_m2"] < 24


def test_topdown_png(tmp_path, capsys):
    out_png = tmp_path / "map.png"
    out = run(capsys, ["topdown", HOUSE, "--out", str(out_png)])
    assert out.strip().startswith(f"wrote {out_png} (storey 0, ") and out.strip().endswith(" m² navigable)")
    image = np.asarray(Image.open(out_png))
    assert image.ndim == 3 and image.shape[0] > 50 and image.shape[1] > 50
    # the command wrote the map figure: titled with the scene, a legend, a scale bar (test_viz checks their content)
    from test_viz import assert_drawn, crop, saved

    from eme_nav.sim.simulator import World
    from eme_nav.viz.topdown import map_figure

    fig = map_figure(World.load(HOUSE).navmap, 0, "test_000")
    expected, boxes = saved(fig, tmp_path / "again.png")
    np.testing.assert_array_equal(image[..., :3], expected)
    for name in ("title", "legend0", "scale_bar0", "axes0"):
        assert_drawn(crop(image[..., :3], boxes[name]), name)


def _read_render(folder):
    files = {p.name for p in folder.iterdir()}
    assert files == {"rgb.png", "depth.npy", "depth.png", "semantic.npy", "category.npy", "semantic.png", "pose.json"}
    return (
        np.asarray(Image.open(folder / "rgb.png")),
        np.load(folder / "depth.npy"),
        np.load(folder / "semantic.npy"),
        json.loads((folder / "pose.json").read_text()),
    )


def test_render_given_pose(tmp_path, capsys):
    out_dir = tmp_path / "r"
    argv = ["render", HOUSE, "--position", "7.1,2.5,0", "--yaw", "45", "--width", "40", "--height", "30"]
    run(capsys, [*argv, "--out", str(out_dir)])
    rgb, depth, semantic, pose = _read_render(out_dir)
    assert rgb.shape == (30, 40, 3) and rgb.dtype == np.uint8 and rgb.std() > 5
    assert depth.shape == (30, 40) and depth.dtype == np.float32
    assert semantic.shape == (30, 40) and semantic.dtype == np.int32
    assert 0.5 < np.median(depth[depth > 0]) < 10 and depth.max() <= 10
    assert len(np.unique(semantic)) > 1
    assert pose["scene"].endswith("test_000.glb")
    assert pose["position"] == pytest.approx([7.1, 2.5, 0.0])
    assert pose["yaw_deg"] == 45.0 and pose["navigable"] is True
    cam = pose["camera"]
    assert (cam["width"], cam["height"], cam["hfov"], cam["sensor_height"], cam["max_depth"]) == (40, 30, 90, 1.25, 10)
    assert cam["intrinsics"][0][0] == pytest.approx(20.0) and cam["intrinsics"][0][2] == pytest.approx(20.0)
    # depth.png and semantic.png are figures of the arrays saved beside them: the 40 x 30 view shown at
    # 256 px or more under a title, beside a colour bar in metres / a legend of the categories in view
    from test_viz import assert_drawn, crop, saved

    from eme_nav.viz.views import LEGEND_ROWS, MIN_SIDE, depth_figure, semantic_figure

    category = np.load(out_dir / "category.npy")
    names = {int(k): v for k, v in pose["categories"].items()}
    title = "depth\nscene\nfrom (x, y, z) m, yaw"  # as many lines as the command's: the layout depends on no more
    for name, fig in (
        ("depth.png", depth_figure(depth, cam["max_depth"], title)),
        ("semantic.png", semantic_figure(category, names, title)),
    ):
        png = np.asarray(Image.open(out_dir / name).convert("RGB"))
        legend = fig.axes[0].get_legend()
        labels = [t.get_text() for t in legend.get_texts()] if legend else []
        expected, boxes = saved(fig, tmp_path / name)
        assert png.shape == expected.shape
        r0, r1, c0, c1 = boxes["axes0"]
        assert c1 - c0 >= MIN_SIDE
        np.testing.assert_array_equal(png[r0:r1, c0:c1], expected[r0:r1, c0:c1])  # the view itself
        assert_drawn(png[:r0], f"{name}'s title")
        if name == "depth.png":
            assert_drawn(crop(png, boxes["axes1"]), "the colour bar", colours=100)
        else:
            assert_drawn(crop(png, boxes["legend0"]), "the category legend")
            shown = len(np.unique(category))
            assert len(labels) == min(shown, LEGEND_ROWS)
            assert shown <= LEGEND_ROWS or labels[-1].startswith(f"{shown - LEGEND_ROWS + 1} more ")


def test_render_samples_start_by_seed(tmp_path, capsys):
    poses = []
    for name, seed in [("a", 3), ("b", 3), ("c", 4)]:
        argv = ["render", HOUSE, "--seed", str(seed), "--width", "8", "--height", "8", "--out", str(tmp_path / name)]
        run(capsys, argv)
        poses.append(json.loads((tmp_path / name / "pose.json").read_text()))
    assert poses[0]["position"] == poses[1]["position"]
    assert poses[0]["position"] != poses[2]["position"]
    assert all(p["navigable"] for p in poses)
    np.testing.assert_array_equal(np.load(tmp_path / "a" / "depth.npy"), np.load(tmp_path / "b" / "depth.npy"))


@pytest.mark.parametrize("argv", [["--position", "-0.075,-3.725,0"], ["--position=-0.075,-3.725,0"]])
def test_a_negative_position_is_a_value_in_both_spellings(argv):
    from eme_nav.cli.common import xyz

    args = build_parser().parse_args(["render", HOUSE, *argv])
    np.testing.assert_array_equal(xyz(args.position), [-0.075, -3.725, 0.0])


def test_argparse_errors_exit_2_naming_what_is_wrong(capsys):
    for argv, fragment in (
        (["render"], "the following arguments are required: scene"),
        (["scene", "info", "x.glb", "--up", "x"], "argument --up: invalid choice: 'x'"),
        (["train", "--envs", "two", "--out", "x"], "argument --envs: 'two' is not an integer"),
        (["train", "--bonus-option", "updates", "--out", "x"], "write KEY=VALUE"),
    ):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        assert fragment in capsys.readouterr().err, argv


# ----------------------------------------------------------------------------- train and eval through the CLI

TINY_TRAIN = ["--scenes", TRAIN_HOUSE, "--envs", "2", "--rollout-steps", "8", "--minibatches", "2"]
TINY_TRAIN += ["--resolution", "36", "--episode-steps", "8", "--feed-forward", "--quiet"]


def test_a_run_trained_by_the_cli_is_evaluated_and_recorded_under_its_bonus(tmp_path, capsys):
    run_dir = tmp_path / "run"
    out = run(capsys, ["train", "--bonus", "rnd", "--total-steps", "16", *TINY_TRAIN, "--out", str(run_dir)])
    assert f"wrote {run_dir / 'ckpt.pt'}" in out
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["bonus"]["name"] == "rnd" and saved["run"]["total_steps"] == 16
    assert saved["policy"]["recurrent"] is False and saved["ppo"]["num_steps"] == 8
    rrd = tmp_path / "eval.rrd"
    argv = ["eval", "--checkpoint", str(run_dir), "--scenes", HOUSE, "--episodes", "1", "--episode-steps", "5"]
    result = json.loads(run(capsys, [*argv, "--json", "--quiet", "--rerun", str(rrd)]))
    assert result["episode_steps"] == 5 and result["overall"]["episodes"] == 1
    assert rrd.read_bytes()[:3] == b"RRF"
    from test_recording import rrd_rows

    rows = rrd_rows(rrd)
    assert rows["/world/rnd/ep0/agent"] == 6  # labelled with the run's bonus: a pose per step, step 0 included
    assert rows["/plots/bonus/rnd/ep0"] == 6  # the checkpoint's bonus, one value per transition + its series name


# ----------------------------------------------------------------------------- deprecated spellings


DEPRECATED = [
    # a command line with an old spelling, the flag the warning names, the command in today's words,
    # and the setting both give
    (["train", "--steps", "2048"], "--total-steps", ["train", "--total-steps", "2048"], "run.total_steps", 2048),
    (["train", "--max-scale", "12"], "--bonus-option max_scale=M", ["train", "--bonus-option", "max_scale=12"],
     "bonus.options", [("max_scale", 12)]),
    (["train", "--reward", "coverage", "--reward-free"], "--reward none", ["train", "--reward", "none"],
     "env.reward", "none"),
    (["eval", "--agent", "random", "--steps", "40"], "--episode-steps",
     ["eval", "--agent", "random", "--episode-steps", "40"], "episode_steps", 40),
    (["record", "--scene", HOUSE, "--steps", "40"], "--episode-steps",
     ["record", "--scene", HOUSE, "--episode-steps", "40"], "eval.episode_steps", 40),
    (["eme-factor", "run", "--steps", "64"], "--rollout-steps", ["eme-factor", "run", "--rollout-steps", "64"],
     "rollout_steps", 64),
    (["demo", "--train-steps", "2048"], "--total-steps", ["demo", "--total-steps", "2048"], "total_steps", 2048),
]  # fmt: skip


@pytest.mark.parametrize("argv,flag,new,dest,value", DEPRECATED, ids=[" ".join(d[0]) for d in DEPRECATED])
def test_a_deprecated_spelling_still_works_and_names_the_new_flag(capsys, argv, flag, new, dest, value):
    old = next(w for w in argv if w in ("--steps", "--max-scale", "--reward-free", "--train-steps"))
    out = ["--out", "o"] if argv[0] == "train" else []
    args = build_parser().parse_args([*argv, *out])
    assert capsys.readouterr().err == f"eme-nav: warning: {old} is deprecated, use {flag} (CHANGELOG.md)\n"
    same = build_parser().parse_args([*new, *out])
    assert capsys.readouterr().err == ""  # today's spelling: no warning
    assert getattr(args, dest) == getattr(same, dest) == value
    if argv[0] == "train":  # the run's settings are the same
        from eme_nav.cli.train import config_from_args

        assert config_from_args(args) == config_from_args(same)


def test_a_deprecated_spelling_runs_the_command(capsys):
    argv = ["eval", "--agent", "random", "--scenes", HOUSE, "--episodes", "1", "--steps", "7", "--json", "--quiet"]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["episode_steps"] == 7
    assert err == "eme-nav: warning: --steps is deprecated, use --episode-steps (CHANGELOG.md)\n"


# ----------------------------------------------------------------------------- the parser itself


def test_version_module_entry_and_a_parser_that_imports_no_torch():
    import subprocess
    import sys

    import eme_nav

    out = subprocess.run([sys.executable, "-m", "eme_nav", "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"eme-nav {eme_nav.__version__}"
    probe = (
        "import sys; from eme_nav.cli import build_parser; build_parser(); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'torch')[:3])"
    )
    imported = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert imported.stdout.strip() == "[]", f"building the parser imported {imported.stdout.strip()}"


def _help_entries(text: str) -> dict[str, str]:
    """``{first option string: its help on one line}`` of a --help page."""
    entries: dict[str, str] = {}
    key = None
    for line in text.split("\noptions:\n", 1)[-1].splitlines():
        if re.match(r"  -", line):
            head, _, rest = line.strip().partition("  ")
            key = head.split(",")[0].split()[0]
            entries[key] = rest.strip()
        elif key and line.startswith(" " * 6):
            entries[key] = f"{entries[key]} {line.strip()}".strip()
    return entries


def _help_pages() -> dict[str, str]:
    return {" ".join(cmd): sub.format_help() for cmd, sub in _subcommands(build_parser())}


def test_every_help_page_shows_one_default_per_option_in_typed_form():
    pages = _help_pages()
    assert len(pages) >= 17
    for cmd, text in pages.items():
        entries = _help_entries(text)
        for option, help_text in entries.items():
            where = f"eme-nav {cmd} {option}: {help_text!r}"
            assert help_text, where
            assert help_text.count("(default:") <= 1, where
            for bad in ("(default: False)", "(default: None)", "(default: [])", "(default: ['", "(default: ())"):
                assert bad not in help_text, where
            assert not re.search(r"\w- \w", help_text), f"{where}: a word broken at its hyphen"
    train = _help_entries(pages["train"])
    assert train["--total-steps"].endswith("(default: 100000)") and train["--bonus"].endswith("(default: eme)")
    assert train["--lr"].endswith("(default: 7e-05)") and train["--envs"].endswith("(default: 8)")
    assert "(default" not in train["--semantic"] and "(default" not in train["--keep-checkpoints"]
    assert _help_entries(pages["bench train"])["--bonuses"].endswith("(default: none eme)")  # as it is typed
    assert _help_entries(pages["render"])["--yaw"].endswith("(default: 0.0)")
    usage = pages["render"].split("\n\n")[0]
    assert "--position X,Y,Z" in usage and "--yaw DEGREES" in usage
    assert "--checkpoint RUN" in pages["eval"].split("\n\n")[0]


def test_help_shows_only_the_spelling_to_use():
    """A deprecated spelling works but --help does not teach it."""
    parsers = dict(_subcommands(build_parser()))
    for argv, *_ in DEPRECATED:
        cmd = argv[0]
        old = next(w for w in argv if w in ("--steps", "--max-scale", "--reward-free", "--train-steps"))
        assert old in _options(parsers[(cmd,)])  # still accepted
        assert not re.search(rf"{old}\b(?!-)", parsers[(cmd,)].format_help()), f"eme-nav {cmd} --help shows {old}"


def test_the_bonus_list_in_train_help_is_read_from_the_registry_when_shown(monkeypatch):
    from eme_nav.bonus import registry

    sub = dict(_subcommands(build_parser()))[("train",)]  # built before the bonus below exists
    names = registry.bonus_names()
    assert f"(one of: {', '.join(names)})" in " ".join(sub.format_help().split())
    monkeypatch.setattr(registry, "bonus_names", lambda: (*names, "probe-bonus"))
    assert "liberty, probe-bonus)" in " ".join(sub.format_help().split())


def test_the_web_viewer_listens_on_this_machine_only_unless_told(tmp_path):
    from eme_nav.cli.view import viewer_command

    rrd = tmp_path / "run.rrd"
    args = build_parser().parse_args(["view", str(rrd), "--web"])
    command, url = viewer_command(args, rrd)
    assert command[command.index("--bind") + 1] == "127.0.0.1" and url.startswith("http://127.0.0.1:9090/")
    args = build_parser().parse_args(["view", str(rrd), "--web", "--host", "0.0.0.0"])
    command, url = viewer_command(args, rrd)
    assert command[command.index("--bind") + 1] == "0.0.0.0" and url.startswith("http://127.0.0.1:")
    assert "--bind" not in viewer_command(build_parser().parse_args(["view", str(rrd)]), rrd)[0]


def test_every_option_has_help():
    missing = [
        (" ".join(cmd), a.option_strings or a.dest)
        for cmd, sub in _subcommands(build_parser())
        for a in sub._actions
        if not a.help and "-h" not in a.option_strings and not isinstance(a, argparse._SubParsersAction)
    ]
    assert not missing, missing


# ----------------------------------------------------------------------------- the docs' command lines


def test_the_readme_command_table_matches_the_parser():
    """Every command of README's table exists, and every --flag it shows is one of that command's options."""
    commands = {cmd: set(_options(sub)) for cmd, sub in _subcommands(build_parser())}
    rows = [line for line in (ROOT / "README.md").read_text().splitlines() if line.startswith("| `eme-nav ")]
    assert len(rows) >= 12
    checked = 0
    for row in rows:
        for usage in re.findall(r"`(eme-nav [^`]*)`", re.split(r"(?<!\\)\|", row)[1]):
            words = usage.split()[1:]
            cmd = tuple(w for w in words[:2] if re.fullmatch(r"[a-z][a-z-]*", w))
            while cmd not in commands:
                cmd = cmd[:-1]
                assert cmd, f"README names a command the parser lacks: {usage}"
            flags = set(re.findall(r"(--[a-z][a-z0-9-]*)", usage))
            assert flags <= commands[cmd], (
                f"{usage}: {sorted(flags - commands[cmd])} are not options of eme-nav {' '.join(cmd)}"
            )
            checked += 1
    assert checked >= 14


FENCE = re.compile(r"^ *```[^\n]*\n(.*?)^ *```", re.S | re.M)
PROGRAM = re.compile(r"^(?:\.venv/bin/)?eme-nav$")
# the docs' placeholders for a value, standing alone as a word: a precision, a seed
PLACEHOLDERS = {"P": "fp32", "S": "0"}


def doc_command_lines() -> list[tuple[str, list[str]]]:
    """``(where, argv)`` of every eme-nav command line in the fenced blocks of README.md and docs/*.md:
    ``eme-nav ...``, ``.venv/bin/eme-nav ...`` and ``torchrun ... -m eme_nav ...``, continuation lines
    joined, one per command of a ``&&``/``;``/``|`` chain, redirections and comments dropped."""
    found = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for block in FENCE.findall(page.read_text()):
            for line in re.sub(r"\\\n", " ", block).splitlines():
                line = re.sub(r"\[(--[^\]]*)\]", r"\1", line)  # an optional part shown in brackets
                try:
                    words = shlex.split(line, comments=True)
                except ValueError:
                    continue  # not shell (an output shown in a fence)
                command: list[str] = []
                for word in [*words, ";"]:
                    if word in ("&&", "||", ";", "|") or word.startswith((">", "2>")):
                        if command and (PROGRAM.match(command[0]) or command[0] == "torchrun"):
                            found.append((f"{page.relative_to(ROOT)}: {' '.join(command)}", command))
                        command = [] if word in ("&&", "||", ";", "|") else ["redirected"]
                    else:
                        command.append(word)
    return found


def _argv(command: list[str]) -> list[str]:
    if command[0] == "torchrun":
        at = command.index("-m")
        assert command[at + 1] == "eme_nav", command
        command = command[at + 1 :]
    return [PLACEHOLDERS.get(w, w) for w in command[1:]]


def test_every_command_line_in_the_docs_parses(capsys):
    lines = doc_command_lines()
    assert len(lines) >= 40 and any(c[0] == "torchrun" for _, c in lines)  # the docs' commands were all found
    failed = []
    for where, command in lines:
        try:
            build_parser().parse_args(_argv(command))
        except SystemExit:
            failed.append(f"{where}\n    {capsys.readouterr().err.strip().splitlines()[-1]}")
    capsys.readouterr()
    assert not failed, "\n".join(failed)


def test_the_docs_teach_no_deprecated_spelling(capsys):
    taught = []
    for where, command in doc_command_lines():
        try:
            build_parser().parse_args(_argv(command))
        except SystemExit:
            pass  # test_every_command_line_in_the_docs_parses names it
        warnings = [w for w in capsys.readouterr().err.splitlines() if "is deprecated" in w]
        taught += [f"{where}\n    {w}" for w in warnings]
    assert not taught, "\n".join(taught)
