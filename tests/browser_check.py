"""Check the built book the way an offline reader sees it: in headless Chromium.

Usage: python tests/browser_check.py book/_build/html [--screenshots DIR]

Every top-level page of the built HTML is loaded from file:// with the network cut off
by the check itself, and the script exits non-zero unless, on every page:

- no http(s) request was made (each one is recorded, then failed);
- every local resource the page asked for loaded;
- every equation (each ``.math`` element Sphinx writes) holds an ``mjx-container``, the
  element MathJax 3 emits, and no TeX error (``mjx-merror``), undefined macro or escape left
  as literal text (``\\text{a\\_b}``) is shown;
- no raw ``\\(``, ``\\[`` or ``$$`` is left in the text outside code blocks;
- every MathJax font the page used loaded.

The network is cut in two independent ways. Through the DevTools protocol (spoken over
``--remote-debugging-pipe``, so no port and no websocket client are needed) the check
pauses every request of the page (Fetch domain, pattern ``*``): file:, data: and blob:
requests continue, anything else is recorded and failed. And Chromium is started with a
proxy on a dead port and a resolver that resolves nothing, so a request the interception
missed still cannot leave the machine; the Network domain records it as attempted.
Only the Python standard library and Debian's ``chromium`` are needed.
"""

import argparse
import base64
import json
import os
import re
import select
import shutil
import sys
import tempfile
import time
from pathlib import Path

LOCAL_SCHEMES = ("file:", "data:", "blob:", "about:")
RAW_DELIMITERS = ("\\(", "\\[", "$$")
PAGE_TIMEOUT_S = 60.0
REDIRECT_RE = re.compile(
    r'<meta\s+http-equiv="refresh"\s+content="\d+;\s*url=([^"]+)"', re.IGNORECASE)
REMOTE_LINK_RE = re.compile(r'\b(?:src|href)\s*=\s*["\']?(?:https?:)?//', re.IGNORECASE)

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-extensions", "--disable-default-apps", "--mute-audio",
    # A request that escapes the interception goes to a dead proxy and resolves nowhere.
    "--proxy-server=127.0.0.1:9", "--proxy-bypass-list=<-loopback>",
    "--host-resolver-rules=MAP * ~NOTFOUND",
    "--window-size=1280,1600", "--remote-debugging-pipe",
)

# Runs in the page after its load event; MathJax's startup promise resolves once the
# initial typesetting is done, document.fonts.ready once the fonts in use have loaded.
PAGE_PROBE_JS = r"""
(async () => {
  const mj = window.MathJax;
  const started = !!(mj && mj.startup && mj.startup.promise);
  if (started) await mj.startup.promise;
  // Lay the typeset page out (that is what requests the fonts it uses), then wait for them.
  document.body.getBoundingClientRect();
  await Promise.race([new Promise(r => requestAnimationFrame(r)),
                      new Promise(r => setTimeout(r, 500))]);
  await document.fonts.ready;
  const maths = [...document.querySelectorAll(".math")];
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  const texts = [];
  for (let n = walker.nextNode(); n; n = walker.nextNode()) {
    if (!n.parentElement.closest("pre, code, script, style, textarea")) texts.push(n.data);
  }
  const fonts = [...document.fonts].filter(f => f.family.replace(/"/g, "").startsWith("MJX"));
  return JSON.stringify({
    mathjax_started: started,
    math_elements: maths.length,
    untypeset: maths.filter(e => !e.querySelector("mjx-container")).length,
    containers: document.querySelectorAll("mjx-container").length,
    display: document.querySelectorAll('mjx-container[display="true"]').length,
    merrors: document.querySelectorAll("mjx-merror").length,
    // MathJax shows an undefined macro as its name in red text (noundefined).
    undefined_macros: [...document.querySelectorAll("mjx-assistive-mml mtext")]
      .map(t => t.textContent).filter(t => t.startsWith("\\")),
    // \text{} takes its argument verbatim: an escape such as \_ in it shows as written.
    literal_tex: [...document.querySelectorAll("mjx-assistive-mml mtext")]
      .map(t => t.textContent).filter(t => !t.startsWith("\\") && t.includes("\\")),
    text: texts.join(" "),
    fonts_loaded: fonts.filter(f => f.status === "loaded").length,
    fonts_failed: fonts.filter(f => f.status === "error").map(f => f.family),
  });
})()
"""


class DevTools:
    """The DevTools protocol over Chromium's debugging pipe (fd 3 in, fd 4 out).

    Messages are JSON objects terminated by a NUL byte. Events that arrive while a
    command waits for its reply go to ``on_event(method, params, session_id)``.
    """

    def __init__(self, chromium, user_data_dir, on_event):
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()
        self.log = log = os.path.join(user_data_dir, "chromium.log")
        argv = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={user_data_dir}", "about:blank"]
        self.pid = os.posix_spawnp(chromium, argv, os.environ, file_actions=[
            (os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0),
            (os.POSIX_SPAWN_OPEN, 1, log, os.O_WRONLY | os.O_CREAT, 0o644),
            (os.POSIX_SPAWN_DUP2, 1, 2),
            (os.POSIX_SPAWN_DUP2, to_chrome_r, 3),
            (os.POSIX_SPAWN_DUP2, from_chrome_w, 4),
        ])
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buffer = b""
        self._next_id = 0
        self.on_event = on_event
        self.seen = set()  # (method, session id) of every event so far, for wait_event

    def send(self, method, params=None, session=None):
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._to_chrome, json.dumps(message).encode() + b"\0")
        return self._next_id

    def call(self, method, params=None, session=None, timeout=PAGE_TIMEOUT_S):
        """Send a command and return its result; raise RuntimeError on a protocol error."""
        wanted = self.send(method, params, session)
        reply = self._pump(lambda m: m.get("id") == wanted, timeout, method)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply["result"]

    def wait_event(self, method, session, timeout=PAGE_TIMEOUT_S):
        """Wait until the event has been seen (perhaps already, while a command waited)."""
        if (method, session) not in self.seen:
            self._pump(lambda m: (m.get("method"), m.get("sessionId")) == (method, session),
                       timeout, method)
        self.seen.discard((method, session))

    def _pump(self, done, timeout, what):
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                message = json.loads(raw)
                if "method" in message:
                    self.seen.add((message["method"], message.get("sessionId")))
                    self.on_event(message["method"], message.get("params", {}),
                                  message.get("sessionId"))
                if done(message):
                    return message
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._from_chrome], [], [], left)[0]:
                raise TimeoutError(f"no answer from Chromium to {what} in {timeout:.0f} s")
            chunk = os.read(self._from_chrome, 1 << 20)
            if not chunk:
                raise RuntimeError(f"Chromium exited while waiting for {what}; its log "
                                   f"ends: {self.log_tail()}")
            self._buffer += chunk

    def log_tail(self, chars=600):
        with open(self.log, errors="replace") as log:
            return log.read()[-chars:].strip()

    def close(self):
        try:
            self.send("Browser.close")
            os.close(self._to_chrome)
        except OSError:
            pass
        for _ in range(50):
            if os.waitpid(self.pid, os.WNOHANG)[0]:
                return
            time.sleep(0.1)
        os.kill(self.pid, 9)
        os.waitpid(self.pid, 0)


class Recorder:
    """Answers paused requests (local ones continue, others fail) and records them."""

    def __init__(self):
        self.devtools = None
        self.reset()

    def reset(self):
        self.remote, self.failed_local, self.exceptions = [], [], []
        self.local_count = 0
        self._urls = {}

    def __call__(self, method, params, session):
        if method == "Fetch.requestPaused":
            url = params["request"]["url"]
            if url.startswith(LOCAL_SCHEMES):
                self.devtools.send("Fetch.continueRequest",
                                   {"requestId": params["requestId"]}, session)
            else:
                self.devtools.send("Fetch.failRequest", {"requestId": params["requestId"],
                                   "errorReason": "BlockedByClient"}, session)
        elif method == "Network.requestWillBeSent":
            url = params["request"]["url"]
            self._urls[params["requestId"]] = url
            if url.startswith(LOCAL_SCHEMES):
                self.local_count += 1
            elif url not in self.remote:
                self.remote.append(url)
        elif method == "Network.loadingFailed":
            url = self._urls.get(params["requestId"], "?")
            if url.startswith(LOCAL_SCHEMES):
                self.failed_local.append(f"{url} ({params.get('errorText')})")
        elif method == "Runtime.exceptionThrown":
            details = params["exceptionDetails"]
            self.exceptions.append(details.get("exception", {}).get("description")
                                   or details.get("text"))


def raw_delimiters(text):
    """The TeX delimiters of RAW_DELIMITERS that occur in ``text``, in that order."""
    return [d for d in RAW_DELIMITERS if d in text]


def page_problems(probe, recorder):
    """Every reason a page fails the check, from its probe result and recorded traffic."""
    problems = [f"requested {url}" for url in recorder.remote]
    problems += [f"could not load {item}" for item in recorder.failed_local]
    problems += [f"script error: {e}" for e in recorder.exceptions]
    if probe["math_elements"] and not probe["mathjax_started"]:
        problems.append("has equations but MathJax did not start")
    if probe["untypeset"]:
        problems.append(f"{probe['untypeset']} of {probe['math_elements']} equations "
                        "not typeset")
    if probe["merrors"]:
        problems.append(f"{probe['merrors']} TeX errors shown")
    if probe["undefined_macros"]:
        problems.append("undefined TeX macros: " + ", ".join(probe["undefined_macros"]))
    if probe["literal_tex"]:
        problems.append("TeX escapes shown as text: " + ", ".join(probe["literal_tex"]))
    found = raw_delimiters(probe["text"])
    if found:
        problems.append("raw TeX left in the text: " + ", ".join(found))
    if probe["fonts_failed"]:
        problems.append("MathJax fonts failed: " + ", ".join(probe["fonts_failed"]))
    if probe["containers"] and not probe["fonts_loaded"]:
        problems.append("equations typeset but no MathJax font loaded")
    return problems


def redirect_target(html):
    """The page a meta-refresh stub (Jupyter Book's index.html) sends the reader to, or None."""
    match = REDIRECT_RE.search(html)
    return match.group(1) if match else None


def open_tab(devtools):
    """A new tab with request interception and the events the check needs."""
    target = devtools.call("Target.createTarget", {"url": "about:blank"})["targetId"]
    session = devtools.call("Target.attachToTarget",
                            {"targetId": target, "flatten": True})["sessionId"]
    devtools.call("Fetch.enable", {"patterns": [{"urlPattern": "*"}]}, session)
    for domain in ("Network", "Page", "Runtime"):
        devtools.call(f"{domain}.enable", {}, session)
    return session


def check_page(devtools, session, recorder, page, screenshots):
    """Load one page, return (probe, problems); save a screenshot if asked."""
    recorder.reset()
    devtools.seen.discard(("Page.loadEventFired", session))
    devtools.call("Page.navigate", {"url": page.resolve().as_uri()}, session)
    devtools.wait_event("Page.loadEventFired", session)
    reply = devtools.call("Runtime.evaluate", {"expression": PAGE_PROBE_JS,
                          "awaitPromise": True, "returnByValue": True}, session)
    if "exceptionDetails" in reply:
        raise RuntimeError(f"{page.name}: probe failed: {reply['exceptionDetails']}")
    probe = json.loads(reply["result"]["value"])
    if screenshots:
        shot = devtools.call("Page.captureScreenshot", {"format": "png"}, session)
        Path(screenshots, page.stem + ".png").write_bytes(base64.b64decode(shot["data"]))
    return probe, page_problems(probe, recorder)


def check_redirect(page, target, pages):
    """Problems of a meta-refresh stub: it must point at a checked page and load nothing."""
    problems = []
    if target not in {p.name for p in pages}:
        problems.append(f"redirects to {target}, which is not a page of the book")
    if REMOTE_LINK_RE.search(page.read_text(encoding="utf-8")):
        problems.append("links a remote resource")
    return problems


def report_line(page, probe, recorder, problems):
    return (f"  {page.name}: {probe['containers']} mjx-container ({probe['display']} "
            f"display) for {probe['math_elements']} equations, {probe['fonts_loaded']} "
            f"MathJax fonts, {recorder.local_count} local requests, "
            f"{len(recorder.remote)} http(s) requests blocked"
            + "".join(f"\n    FAIL: {p}" for p in problems))


def check_pages(devtools, recorder, pages, screenshots):
    """Check each page in one tab; print a line per page; return (failures, equations)."""
    session = open_tab(devtools)
    failures = equations = 0
    for page in pages:
        target = redirect_target(page.read_text(encoding="utf-8"))
        if target is not None:
            problems = check_redirect(page, target, pages)
            print(f"  {page.name}: redirect to {target} (checked as that page)"
                  + "".join(f"\n    FAIL: {p}" for p in problems))
        else:
            probe, problems = check_page(devtools, session, recorder, page, screenshots)
            print(report_line(page, probe, recorder, problems))
            equations += probe["containers"]
        failures += bool(problems)
    return failures, equations


def run(html_dir, chromium, screenshots=None):
    """Check every top-level page of ``html_dir``; return the exit status (0 = all passed)."""
    pages = sorted(Path(html_dir).glob("*.html"))
    if not pages:
        print(f"browser check: no HTML pages in {html_dir}; build the book first")
        return 1
    start = time.monotonic()
    recorder = Recorder()
    with tempfile.TemporaryDirectory(prefix="browser-check-") as profile:
        recorder.devtools = devtools = DevTools(chromium, profile, recorder)
        try:
            failures, equations = check_pages(devtools, recorder, pages, screenshots)
        finally:
            devtools.close()
    passed = len(pages) - failures
    if not equations:  # the book-wide check: the pages above had math to check at all
        print("  (the book): FAIL: no page has a typeset equation")
        failures += 1
    print(f"browser check: {len(pages)} pages, {equations} equations typeset offline, "
          f"{time.monotonic() - start:.1f} s")
    print(f"browser-check: {passed} passed, {failures} failed")
    return 1 if failures else 0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("html_dir", help="the built book, e.g. book/_build/html")
    parser.add_argument("--chromium", default=shutil.which("chromium") or "chromium",
                        help="the Chromium executable (default: chromium on PATH)")
    parser.add_argument("--screenshots", metavar="DIR",
                        help="also save a PNG of each page into DIR")
    args = parser.parse_args(argv)
    if not shutil.which(args.chromium):
        print(f"browser check: FAILED: no Chromium at {args.chromium!r}")
        return 2
    if args.screenshots:
        os.makedirs(args.screenshots, exist_ok=True)
    try:
        return run(args.html_dir, args.chromium, args.screenshots)
    except (TimeoutError, RuntimeError) as error:
        print(f"browser check: FAILED: {error}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
