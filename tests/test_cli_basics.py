"""The package imports, the CLI lists its commands, usage errors exit 2."""

import subprocess
import sys

import pytest

from usdexpr.cli import main as cli_main


def test_import_and_version():
    import usdexpr

    assert usdexpr.__version__
    assert issubclass(usdexpr.errors.InputError, usdexpr.UsdExprError)


def test_help_in_process(capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main.main(["--help"])
    assert exc.value.code == 0
    assert "usdexpr" in capsys.readouterr().out


def test_help_subprocess():
    r = subprocess.run([sys.executable, "-m", "usdexpr", "--help"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "commands" in r.stdout


def test_no_command_exits_2():
    assert cli_main.main([]) == 2


def test_unknown_command_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main.main(["no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_image_writes_are_byte_identical(tmp_path):
    import time

    import numpy as np

    from usdexpr.io.images import read_image, write_image

    img = np.random.default_rng(0).random((9, 7, 3)).astype(np.float32)
    for ext in ("png", "exr"):
        a, b = tmp_path / f"a.{ext}", tmp_path / f"b.{ext}"
        write_image(a, img, bits=32 if ext == "exr" else None)
        time.sleep(1.1)  # a timestamp in the header would now differ
        write_image(b, img, bits=32 if ext == "exr" else None)
        assert a.read_bytes() == b.read_bytes(), ext
        assert np.abs(read_image(a) - img).max() <= (0.5 / 255 if ext == "png" else 0)


@pytest.mark.parametrize("command", [["infer", "s.usda", "p.json", "--out", "f.json"], ["synth", "s.usda", "p.json",
                                     "--out", "f.png"], ["map", "--subject", "s.usda", "--driver", "d.usda", "--out",
                                     "o.usda"], ["eval-propagation", "s.usda", "heldout"]])
def test_prior_noise_must_be_positive_everywhere(command, capsys):
    """One --prior-noise argument for every command that has it: 0, an infinite or a non-number is a usage error."""
    for bad in ("0", "-1", "inf", "nan", "x"):
        with pytest.raises(SystemExit) as exc:
            cli_main.main(command + ["--prior-noise", bad])
        assert exc.value.code == 2
        assert "--prior-noise" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["synth", "s.usda", "p.json", "--out", "f.png"], ["eval", "s.usda", "heldout"],
                                     ["map", "--subject", "s.usda", "--driver", "d.usda", "--out", "o.usda"],
                                     ["edit", "s.usda"]])
def test_locality_must_be_a_nonnegative_number(command, capsys):
    """--locality 0 is the paper's eq. 2; a negative, infinite or non-number value is a usage error."""
    for bad in ("-0.1", "inf", "nan", "x"):
        with pytest.raises(SystemExit) as exc:
            cli_main.main(command + ["--locality", bad])
        assert exc.value.code == 2
        assert "--locality" in capsys.readouterr().err


def test_every_cli_module_is_a_command():
    """cli/ holds one module per command besides _common and main; each defines what main's registry reads."""
    import importlib
    import pkgutil

    import usdexpr.cli

    names = [i.name for i in pkgutil.iter_modules(usdexpr.cli.__path__)
             if not i.name.startswith("_") and i.name != "main"]
    assert names
    for name in names:
        mod = importlib.import_module(f"usdexpr.cli.{name}")
        missing = [a for a in ("NAME", "HELP", "add_arguments", "main") if not hasattr(mod, a)]
        assert not missing, f"usdexpr.cli.{name} lacks {missing}"


def test_every_command_that_writes_has_json_and_progress_where_it_loops():
    """--json on every command that produces something; --progress on the per-frame loops."""
    import argparse

    for name in ("build", "map", "stitch", "render", "job", "validate", "inspect", "compare", "render-test"):
        parser = cli_main.build_parser(only=name)
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
        opts = {o for a in sub._actions for o in a.option_strings}
        assert "--json" in opts, name
        if name in ("map", "render"):
            assert "--progress" in opts, name


def test_parser_for_one_command_equals_the_full_one():
    """Running one command builds that command's parser alone, with the same options."""
    import argparse

    full = cli_main.build_parser()
    choices = next(a for a in full._actions if isinstance(a, argparse._SubParsersAction)).choices
    for name in ("compare", "map", "render-test"):
        alone = next(a for a in cli_main.build_parser(only=name)._actions
                     if isinstance(a, argparse._SubParsersAction)).choices
        assert list(alone) == [name]
        assert [a.option_strings for a in alone[name]._actions] == [a.option_strings for a in choices[name]._actions]


def test_the_console_script_freezes_its_set_up_and_a_call_from_python_does_not(tmp_path):
    import gc

    missing = [str(tmp_path / "none.usda"), str(tmp_path / "none.json"), "--out", str(tmp_path / "x.png")]
    before = gc.get_freeze_count()
    assert cli_main.main(["synth", *missing]) == 1
    assert gc.get_freeze_count() == before and gc.isenabled()
    code = ("import gc, sys\nfrom usdexpr.cli import main as m\n"
            f"code = m.main(['synth', *{missing!r}], process=True)\n"
            "print(code, gc.get_freeze_count() > 1000, gc.isenabled(), 'usdexpr.cli.synth' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["1", "True", "True", "True"]
    assert "none.json" in r.stderr
