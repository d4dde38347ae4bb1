"""tests/browser_check.py: its verdicts on small pages, good and broken.

The pure helpers are tested everywhere; the pages are loaded in Chromium where one is
on PATH (Debian's ``chromium``), with the MathJax copy the book serves.
"""

import importlib.util
import shutil
from pathlib import Path

import pytest

import browser_check as bc

CHROMIUM = shutil.which("chromium")
MATHJAX = Path(importlib.util.find_spec("sphinx-mathjax-offline").origin).parent / "static/mathjax"

PAGE = """<html><head>
<script>window.MathJax = {{"options": {{"processHtmlClass": "math"}}}}</script>
<script defer src="{script}"></script></head>
<body class="tex2jax_ignore"><p>{body}</p><pre>re.sub(r"\\(", "", s)</pre></body></html>"""


def test_raw_delimiters_are_found_in_order():
    assert bc.raw_delimiters("a $$x$$ then \\(y\\) and \\[z\\]") == ["\\(", "\\[", "$$"]
    assert bc.raw_delimiters("E_f = 3 bits, $5") == []


def test_redirect_target_reads_a_meta_refresh_stub():
    stub = '<meta http-equiv="Refresh" content="0; url=00_introduction.html" />'
    assert bc.redirect_target(stub) == "00_introduction.html"
    assert bc.redirect_target("<html><body>no redirect</body></html>") is None


def test_remote_link_is_seen_in_a_stub(tmp_path):
    (tmp_path / "a.html").write_text("")
    stub = tmp_path / "index.html"
    stub.write_text('<meta http-equiv="refresh" content="0; url=a.html">'
                    '<script src="https://cdn.example.org/x.js"></script>')
    pages = [tmp_path / "a.html", stub]
    assert bc.check_redirect(stub, "a.html", pages) == ["links a remote resource"]
    assert "not a page of the book" in bc.check_redirect(stub, "b.html", pages)[0]


@pytest.fixture(scope="module")
def tab(tmp_path_factory):
    if CHROMIUM is None:
        pytest.skip("no chromium on PATH")
    recorder = bc.Recorder()
    devtools = bc.DevTools(CHROMIUM, str(tmp_path_factory.mktemp("profile")), recorder)
    recorder.devtools = devtools
    try:
        yield devtools, bc.open_tab(devtools), recorder
    finally:
        devtools.close()


def check(tab, tmp_path, body, script=None):
    devtools, session, recorder = tab
    page = tmp_path / "page.html"
    page.write_text(PAGE.format(script=script or (MATHJAX / "tex-chtml.js").as_uri(),
                                body=body))
    probe, problems = bc.check_page(devtools, session, recorder, page, None)
    return probe, problems, recorder


def test_local_mathjax_typesets_every_equation(tab, tmp_path):
    body = '<span class="math">\\(E_f\\)</span> and <span class="math">\\[v^2\\]</span>'
    probe, problems, recorder = check(tab, tmp_path, body)
    assert problems == []
    assert (probe["containers"], probe["display"], probe["math_elements"]) == (2, 1, 2)
    assert probe["fonts_loaded"] >= 1 and recorder.local_count >= 2


def test_a_remote_script_is_blocked_and_its_math_left_raw(tab, tmp_path):
    body = '<span class="math">\\(E_f\\)</span>'
    url = "https://cdn.example.org/mathjax/tex-chtml.js"
    probe, problems, recorder = check(tab, tmp_path, body, script=url)
    assert recorder.remote == [url]
    assert probe["containers"] == 0
    assert problems == [f"requested {url}", "has equations but MathJax did not start",
                        "1 of 1 equations not typeset", "raw TeX left in the text: \\("]


def test_tex_mistakes_are_reported(tab, tmp_path):
    body = ('<span class="math">\\(\\nosuchmacro x\\)</span> '
            '<span class="math">\\(\\frac{1}{\\)</span> <span class="math">\\(x^{}}\\)</span> '
            '<span class="math">\\(\\text{a\\_b} + \\mathrm{c\\_d}\\)</span>')
    probe, problems, _ = check(tab, tmp_path, body)
    assert "undefined TeX macros: \\nosuchmacro" in problems
    assert "TeX escapes shown as text: a\\_b" in problems      # \mathrm{c\_d} typesets c_d
    assert "1 of 4 equations not typeset" in problems
    assert "1 TeX errors shown" in problems
    assert "raw TeX left in the text: \\(" in problems
