"""docs/cli.md against the parsers and the real outputs; the defaults every ``--help`` shows;
the ``--inner`` / ``--bullet-inner`` alias."""

import argparse
import json
import re
from pathlib import Path

import pytest

from qpmpc.cli.main import build_parser, main
from qpmpc.cli.reference import BEGIN, END, generate, render

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "cli.md"


def _parsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    return dict(next(a for a in parser._actions if a.dest == "command").choices)


def test_the_flag_reference_in_docs_cli_md_is_fresh():
    text = DOC.read_text(encoding="utf-8")
    assert render(text) == text, "docs/cli.md is stale: run python -m qpmpc.cli.reference"


def test_the_reference_names_every_flag_of_every_subcommand():
    ref = generate()
    for name, p in _parsers().items():
        assert f"### `qpmpc {name}`" in ref
        for a in p._actions:
            for flag in a.option_strings:
                if a.help != argparse.SUPPRESS and flag not in ("-h", "--help"):
                    assert f"`{flag}`" in ref, f"{name} {flag} missing from docs/cli.md"


def test_render_refuses_a_document_without_markers():
    with pytest.raises(ValueError, match="markers"):
        render("# no markers here\n")
    assert render(f"a\n{BEGIN}\nold\n{END}\nb\n").startswith(f"a\n{BEGIN}\n## Every subcommand")


#: Subcommands whose flags are owned elsewhere: bench's come from bench/options.py.
NOT_CHECKED_FOR_DEFAULTS = {"bench"}


def test_every_help_text_says_its_default():
    """Every optional flag that takes a value says what happens without it ("default ...");
    switches and required flags need not."""
    missing = []
    for name, p in _parsers().items():
        if name in NOT_CHECKED_FOR_DEFAULTS:
            continue
        groups = [g for g in p._mutually_exclusive_groups if g.required]
        exclusive = {id(a) for g in groups for a in g._group_actions}
        for a in p._actions:
            if not a.option_strings or isinstance(a, argparse._HelpAction):
                continue
            assert a.help, f"{name} {a.option_strings[0]} has no help text"
            if a.nargs == 0 or a.required or id(a) in exclusive:
                continue
            if "default" not in a.help:
                missing.append(f"{name} {a.option_strings[0]}")
    assert not missing, f"help without a default: {missing}"


def _documented_keys() -> set[str]:
    text = DOC.read_text(encoding="utf-8")
    json_part = text[text.index("## JSON formats") : text.index("## Bad input")]
    return set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)", json_part))


def _keys(doc: dict, depth: int = 2) -> set[str]:
    """Keys of ``doc`` and of its nested objects down to ``depth`` levels."""
    out = set()
    for k, v in doc.items():
        out.add(k)
        if depth > 1 and isinstance(v, dict):
            out |= _keys(v, depth - 1)
    return out


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--scenario", "circle", "--duration", "0.5"],
        ["simulate", "--scenario", "circle", "--duration", "0.5", "--plant", "dynamic"],
        ["verify-terminal", "--v-r", "0.3", "--w-r", "0.3", "--samples", "20"],
        ["verify-terminal", "--mode", "paper", "--v-r", "0.3", "--w-r", "0.3", "--samples", "20"],
    ],
    ids=["simulate", "simulate-dynamic", "verify-lqr", "verify-paper"],
)
def test_every_json_key_a_run_writes_is_documented(argv, tmp_path, capsys):
    out = tmp_path / "run.json"
    rc = main([*argv, "--json", str(out), "--no-progress"])
    assert rc in (0, 1), capsys.readouterr().err  # verify-terminal --mode paper fails: 1
    doc = json.loads(out.read_text())
    # Second-level keys of the settings objects (dynamic_plant.params...) are documented
    # in their plant's own page; here the top level and the metric / terminal / timing keys.
    shallow = {"dynamic_plant", "bullet_plant", "cell", "one_step", "pieces"}
    keys = {k for k in doc} | {
        k for name, v in doc.items() if isinstance(v, dict) and name not in shallow for k in v
    }
    undocumented = sorted(keys - _documented_keys() - {"p50", "p99", "max"})
    assert not undocumented, f"keys of {argv[0]} JSON not in docs/cli.md: {undocumented}"


def test_paper_json_keys_are_documented():
    from qpmpc.run.paper_figures import PaperSettings, choices, paper_document

    settings = PaperSettings()
    keys = _keys(paper_document({}, {}, settings), 1) | set(choices(settings))
    assert not sorted(keys - _documented_keys())


def _args(*argv: str) -> argparse.Namespace:
    return build_parser("simulate").parse_args(["simulate", "--scenario", "circle", *argv])


def test_inner_is_canonical_for_both_plants_and_bullet_inner_its_alias():
    from qpmpc.cli.simulate import builder_options

    assert builder_options(_args("--plant", "dynamic", "--inner", "pd"))["dynamic"] == {
        "inner": "pd"
    }
    for flag in ("--inner", "--bullet-inner"):
        opts = builder_options(_args("--plant", "bullet", flag, "pd"))
        assert opts["bullet"] == {"inner": "pd"} and opts["dynamic"] == {}
    same = builder_options(_args("--plant", "bullet", "--inner", "pd", "--bullet-inner", "pd"))
    assert same["bullet"] == {"inner": "pd"}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--plant", "bullet", "--inner", "pd", "--bullet-inner", "smc"], "disagree"),
        (["--inner", "pd"], "only valid with --plant dynamic (--inner also with --plant bullet)"),
        (["--plant", "dynamic", "--bullet-inner", "pd"], "only valid with --plant bullet"),
    ],
)
def test_inner_flags_refused_where_they_do_nothing(argv, message, capsys, tmp_path):
    out = tmp_path / "never.json"
    argv = ["simulate", "--scenario", "circle", *argv, "--json", str(out), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()
