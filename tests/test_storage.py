"""Checked reads and checked output paths (patrolbook.storage), on real damaged files;
the code text that the caches are keyed by."""

from __future__ import annotations

import io
import pickle
import re
import tokenize
from pathlib import Path

import pytest
import torch

from patrolbook.storage import (DamagedFileError, check_output_dir, check_output_file,
                                check_torch_file, code_text, source_digest)
from patrolbook.config import PatrolConfig
from patrolbook.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from patrolbook.train import TrainConfig, build_actor_critic


@pytest.fixture
def torch_file(tmp_path):
    path = tmp_path / "w.pt"
    torch.save({"w": torch.arange(1000.0)}, path)
    return path


def test_a_whole_torch_file_passes(torch_file):
    check_torch_file(torch_file)


@pytest.mark.parametrize("damage, words", [
    (lambda b: b[: len(b) // 2], "is truncated"),
    (lambda b: b"", "is truncated"),
    (lambda b: b[:600] + bytes(x ^ 0xFF for x in b[600:664]) + b[664:], "is corrupted"),
    (lambda b: b"just text, not a zip", "is not a torch file"),
])
def test_damaged_torch_files_are_refused_saying_which(torch_file, damage, words):
    torch_file.write_bytes(damage(torch_file.read_bytes()))
    with pytest.raises(DamagedFileError, match=words):
        check_torch_file(torch_file)


def test_load_checkpoint_names_a_non_finite_tensor_and_still_refuses_pickled_code(tmp_path, capfd):
    cfg = TrainConfig(total_steps=40, learning_starts=20, c1=4, c2=4, hidden=8)
    ac = build_actor_critic(cfg)
    with torch.no_grad():
        ac.state_dict()["critic.head.0.bias"][1] = float("inf")
    save_checkpoint(tmp_path / "checkpoint.pt", ac, cfg, PatrolConfig(), step=40)
    with pytest.raises(CheckpointError,
                       match=r"state_dict\['critic.head.0.bias'\] holds 1 non-finite"):
        load_checkpoint(tmp_path)

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))
    torch.save({"format": "x", "evil": Evil()}, tmp_path / "evil.pt", pickle_module=pickle)
    with pytest.raises(CheckpointError, match="weights_only"):
        load_checkpoint(tmp_path / "evil.pt")
    assert "pwned" not in capfd.readouterr().out  # the pickled code never ran


def test_output_paths(tmp_path):
    a_file = tmp_path / "f"
    a_file.write_text("x")
    assert check_output_dir(tmp_path / "new" / "deeper", "--out") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checked, not created
    with pytest.raises(NotADirectoryError, match="--out .* is a file"):
        check_output_dir(a_file, "--out")
    with pytest.raises(NotADirectoryError, match="is a file"):
        check_output_dir(a_file / "sub", "--out")
    check_output_file(a_file, "--cache")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        check_output_file(tmp_path / "missing" / "b.json", "--cache")
    with pytest.raises(IsADirectoryError, match="--cache"):
        check_output_file(tmp_path, "--cache")


# --- the code text the caches are keyed by ----------------------------------------------
MODULES = sorted(Path(__file__).resolve().parents[1].glob("patrolbook/**/*.py"))

SAMPLE = '''"""Module doc."""
import os  # why

X = 1
"""Attribute doc, \u00e9."""
s = """a   

b  """
y = "\u00e9"; "doc after a non-ASCII character"
def f(x):
    """Doc.

    more"""

    return x  # a # comment   
t = "# not a comment"
print("""kept
""")
'''


def test_code_text_drops_docstrings_comments_and_blank_lines_only():
    assert code_text(SAMPLE) == '''import os
X = 1
s = """a   

b  """
y = "\u00e9";
def f(x):
    return x
t = "# not a comment"
print("""kept
""")'''


def test_code_text_counts_rows_as_python_does():
    # a form feed is whitespace to Python and a line break to str.splitlines
    source = 'x = 1\n\x0cy = 2  # c\nz = 3\n"""doc"""\nw = "\u2028"  # in a literal\n'
    assert code_text(source) == 'x = 1\n\x0cy = 2\nz = 3\nw = "\u2028"'


@pytest.mark.parametrize("a, b", [
    # a comment or blank row after a backslash ends the statement: t = a, then -b alone
    ("t = a \\\n# the penalty\n- b\n", "t = a \\\n- b\n"),
    ("t = a \\\n\n- b\n", "t = a \\\n- b\n"),
    # spaces inside a literal whose row also holds a string statement
    ('"d"; x = """a   \nb"""\n', '"d"; x = """a\nb"""\n'),
])
def test_code_text_tells_apart_programs_that_differ(a, b):
    assert code_text(a) != code_text(b)


def test_code_text_reads_a_byte_order_mark_as_python_does():
    assert code_text("\ufeffx = 1  # c\n") == "x = 1"


def _tokens(source, drop_string_statements):
    """The source's tokens, by lexing alone, statement ends included: without comments,
    blank rows and indentation (a suite that was only a docstring has none left), and
    optionally without the logical lines made of string literals only."""
    toks, line = [], []
    for t in tokenize.generate_tokens(io.StringIO(source).readline):
        if t.type in (tokenize.COMMENT, tokenize.NL, tokenize.INDENT, tokenize.DEDENT):
            continue
        if t.type in (tokenize.NEWLINE, tokenize.ENDMARKER):
            if not (drop_string_statements and line and all(k == tokenize.STRING for k, _ in line)):
                toks += line + [(tokenize.NEWLINE, "")] * bool(line)
            line = []
        else:
            line.append((t.type, t.string))
    return toks


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_code_text_keeps_every_token_of_the_code(path):
    source = path.read_text(encoding="utf-8")
    assert _tokens(code_text(source), False) == _tokens(source, True)


def test_only_code_edits_move_the_digest():
    source = (MODULES[0].parent / "config.py").read_text(encoding="utf-8")
    docs = re.sub(r'""".*?"""', '"""Reworded."""', source, flags=re.S)
    docs = re.sub(r"#[^\n'\"]*$", "# reworded", docs, flags=re.M)
    assert docs != source and code_text(docs) == code_text(source)
    assert code_text(source.replace("polyak: float = 0.99", "polyak: float = 0.98")) != \
        code_text(source)
    assert code_text(source.replace("\n    def ", "\n\n    def ")) == code_text(source)
    digests = [source_digest(m) for m in (["reward"], ["config"], ["config", "reward"])]
    assert len(set(digests)) == 3
