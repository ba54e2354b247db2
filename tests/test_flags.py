"""The flag registry: every code unique and round-tripping through its text, the fit's
bit flags all registered, and the texts the stages write mapped back to their codes."""

import pickle
import string

import pytest

from pilevision.fit.flank import FitFlag
from pilevision.flags import FLAGS, Flag, code_of, codes, flag, table_markdown


def _filled(code):
    fields = {n: 1.5 for _, n, _, _ in string.Formatter().parse(FLAGS[code].text) if n}
    return flag(code, **fields)


@pytest.mark.parametrize("code", sorted(FLAGS))
def test_every_flag_text_reads_back_as_its_code(code):
    f = _filled(code)
    assert isinstance(f, str) and f.code == code
    assert code_of(str(f)) == code                  # as read back from frames.csv
    assert code_of(str(f) + " (with a hint)") == code
    assert pickle.loads(pickle.dumps(f)).code == code   # through the process executor


def test_fit_bit_flags_are_registered():
    assert {m.name.lower() for m in FitFlag} <= set(FLAGS)


def test_unknown_texts_and_codes():
    assert code_of("something no stage says") == "other"
    with pytest.raises(KeyError, match="unknown flag code"):
        flag("no_such_flag")
    assert codes(["no_tail", Flag("x", "peak_gap"), "no_tail"]) == ("no_tail", "peak_gap")


def test_the_docs_table_lists_every_code():
    table = table_markdown()
    assert all(f"`{c}`" in table for c in FLAGS)
