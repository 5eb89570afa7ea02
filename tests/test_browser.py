"""End-to-end browser test: the interactive-modeling notebook in a real JupyterLab, driven by headless Chromium.

What it does (about a minute): start JupyterLab on 127.0.0.1 (free port, random token, temp runtime/config
dirs) on a temporary copy of ``notebooks/08_interactive_modeling.ipynb`` (so the committed notebook and its
stored outputs are never touched by JupyterLab's autosave), open it in the system Chromium through
Playwright's Python API (``executable_path=/usr/bin/chromium``; never a Playwright browser download), run
all cells from the menu, type a new seed into the editor's "seed" box, and check that the detailization counter /
timing label and the detailed image changed and that no error output appeared. A screenshot is saved to
``outputs/browser_test.png``. The server is always terminated.

The server runs with the interactive pyvista backend of ``make lab`` (``ARTDECO_PYVISTA_BACKEND=html``; the
notebook's first cell keeps the editor's own pictures static, its section 5 switches to the setting): the test
waits for the field explorer's vtk.js canvas, drags the mouse across it and asserts that the view's pixels changed
(it turned), then clicks the explorer's slice-axis button "x" and asserts that the new scene differs from the first
one; the three pictures go to ``outputs/browser_explore_{before,dragged,control}.png``.

Skipped (with the reason) only when /usr/bin/chromium is absent: ``bash scripts/install_chromium.sh``
installs it when run as root.
"""
from __future__ import annotations

import importlib.util
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK = ROOT / "notebooks" / "08_interactive_modeling.ipynb"
CHROMIUM = Path("/usr/bin/chromium")
SCREENSHOT = ROOT / "outputs" / "browser_test.png"
LAUNCH_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync"]
SHOTS = {n: ROOT / "outputs" / f"browser_explore_{n}.png" for n in ("before", "dragged", "control")}
BACKEND = "html"  # the interactive backend `make lab` uses; the notebook's own first cell keeps the editor static
DRAG_TRIES = 3  # drags before the test gives up on the view turning
MIN_CHANGED = 0.02  # a turned / re-sliced view changes at least this fraction of the 3D view's pixels
RUN_ALL_TIMEOUT_S = 150  # all cells of notebook 08 (<= 90 s on a 2-core CPU) plus kernel start-up
EDIT_TIMEOUT_S = 60  # one edit: one detailization + two views

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(),
                                reason="Chromium not found at /usr/bin/chromium; run `bash scripts/install_chromium.sh` "
                                       "as root (apt-get install chromium) to enable the browser test")


_SETTINGS = {"@jupyterlab/apputils-extension/notification": {"fetchNews": "false", "checkForUpdates": False},
             "@jupyterlab/notebook-extension/tracker": {"autoStartDefaultKernel": True}}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_server(url: str, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"JupyterLab exited early with code {proc.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.5)
    raise TimeoutError(f"JupyterLab did not answer {url} within {timeout:.0f} s")


@pytest.fixture
def jupyterlab(tmp_path):
    """A JupyterLab server on a temp copy of notebook 08 -> (base_url, token, notebook_name, log_path)."""
    jupyter = Path(sys.executable).with_name("jupyter")
    if not jupyter.exists():
        pytest.fail(f"jupyter not found next to the test's python ({jupyter}); install the dev extras")
    assert NOTEBOOK.exists(), f"{NOTEBOOK} is missing"
    work = tmp_path / "lab"
    work.mkdir()
    shutil.copy(NOTEBOOK, work / NOTEBOOK.name)
    port, token = _free_port(), secrets.token_hex(16)
    env = {**os.environ, "JUPYTER_RUNTIME_DIR": str(tmp_path / "runtime"), "JUPYTER_CONFIG_DIR": str(tmp_path / "cfg"),
           "JUPYTER_DATA_DIR": str(tmp_path / "data"), "VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow",
           "PYVISTA_OFF_SCREEN": "true", "ARTDECO_PYVISTA_BACKEND": BACKEND}
    log = tmp_path / "jupyterlab.log"
    for plugin, values in _SETTINGS.items():  # user settings: no news toast, start the notebook's kernel unasked
        f = tmp_path / "settings" / f"{plugin}.jupyterlab-settings"
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(json.dumps(values))
    cmd = [str(jupyter), "lab", "--no-browser", "--ip=127.0.0.1", f"--port={port}", "--port-retries=0",
           f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={work}",
           "--LabApp.news_url=None", "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
           "--LabApp.extension_manager=readonly", "--ServerApp.terminals_enabled=False",
           f"--LabApp.workspaces_dir={tmp_path / 'workspaces'}", f"--LabApp.user_settings_dir={tmp_path / 'settings'}"]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        cmd.append("--allow-root")  # containers / CI often run as root; JupyterLab refuses without it
    with open(log, "wb") as f:
        proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        try:
            _wait_for_server(f"{base}/api/status?token={token}", proc)
        except (RuntimeError, TimeoutError) as e:
            pytest.fail(f"{e}; server log tail:\n{log.read_text(errors='replace')[-2000:]}")
        yield base, token, NOTEBOOK.name, log
    finally:
        _stop(proc)


def _stop(proc: subprocess.Popen) -> None:
    """Terminate the server and its kernels (its own process group, started above)."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=15)
        except (subprocess.TimeoutExpired, ProcessLookupError):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(timeout=5)
    try:  # kernels the server started share its process group; make sure none outlives it
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


# JS helpers evaluated in the page
_CELLS_DONE = """() => {
  const prompts = [...document.querySelectorAll('.jp-CodeCell .jp-InputArea-prompt')].map(p => p.textContent.trim());
  return prompts.length > 0 && prompts.every(p => /^\\[\\d+\\]:$/.test(p));
}"""
_ERRORS = """() => [...document.querySelectorAll(
    '.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"], .jp-RenderedText[data-mime-type="application/vnd.jupyter.stderr"]')]
  .map(e => e.textContent.slice(0, 500))"""
_EDITOR_STATE = """() => {
  const labels = [...document.querySelectorAll('.widget-label')].map(e => e.textContent)
    .filter(t => t.startsWith('detailization #'));
  const imgs = [...document.querySelectorAll('.jupyter-widgets.widget-image, img.widget-image')].map(e => e.src);
  return {label: labels.length ? labels[labels.length - 1] : null, images: imgs};
}"""


def _accept_kernel_dialog(page, wait_ms: int = 5000) -> None:
    """Older layouts / settings may still ask "Select Kernel": accept the notebook's own kernel."""
    try:
        page.wait_for_selector(".jp-Dialog", timeout=wait_ms)
    except Exception:  # playwright TimeoutError: no dialog, the kernel starts by itself
        return
    page.locator(".jp-Dialog .jp-mod-accept").first.click()


def _run_all_cells(page, tries: int = 6) -> None:
    """Run > Run All Cells. On a loaded machine the first click on the menu bar can land before JupyterLab has
    wired its menus (the menu does not open), so open the menu again until the item shows up."""
    for attempt in range(tries):
        _accept_kernel_dialog(page, wait_ms=500)
        if attempt % 2 == 0:  # the menu bar: Run > Run All Cells
            page.locator(".lm-MenuBar-item", has_text=re.compile(r"^Run$")).first.click()
            item = page.locator(".lm-Menu-item[data-command='notebook:run-all-cells']").first  # label-independent
        else:  # the command palette (Ctrl+Shift+C), typed
            page.locator(".jp-Notebook").first.click()
            page.keyboard.press("Control+Shift+C")
            page.keyboard.type("Run All Cells")
            item = page.locator(".lm-CommandPalette-item[data-command='notebook:run-all-cells']").first
        try:
            item.wait_for(state="visible", timeout=10_000)
        except Exception:  # playwright TimeoutError: menu did not open; close whatever is open and retry
            page.keyboard.press("Escape")
            page.wait_for_timeout(1000)
            continue
        item.click()
        return
    raise AssertionError(f"the Run menu never showed 'Run All Cells' in {tries} tries")


def test_interactive_notebook_in_chromium(jupyterlab):
    playwright_sync = pytest.importorskip("playwright.sync_api", reason="python package playwright not installed")
    base, token, name, log = jupyterlab
    if importlib.util.find_spec("trame_pyvista") is None and importlib.util.find_spec("trame") is None:
        pytest.fail(f"the {BACKEND!r} pyvista backend needs the lab extra: pip install -e '.[lab]' (make setup does)")
    t0 = time.monotonic()
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=LAUNCH_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            try:
                page.goto(f"{base}/lab/tree/{name}?token={token}", wait_until="domcontentloaded", timeout=60_000)
                page.wait_for_selector(".jp-Notebook .jp-Cell", timeout=60_000)
                _accept_kernel_dialog(page)
                page.wait_for_function("() => /\\| Idle/.test(document.getElementById('jp-main-statusbar')?.textContent || '')", timeout=60_000, polling=500)
                _run_all_cells(page)
                page.wait_for_function(_CELLS_DONE, timeout=RUN_ALL_TIMEOUT_S * 1000, polling=1000)
                page.wait_for_function("() => [...document.querySelectorAll('.widget-label')]"
                                       ".some(e => e.textContent.startsWith('detailization #'))", timeout=30_000)
                before = page.evaluate(_EDITOR_STATE)
                t_run = time.monotonic() - t0
                seed = (page.locator(".widget-inline-hbox")
                        .filter(has=page.locator("label.widget-label", has_text=re.compile(r"^seed$")))
                        .locator("input").first)
                seed.scroll_into_view_if_needed()
                seed.fill("5")  # a new start shape: exactly one detailization, new pictures
                seed.press("Enter")
                page.wait_for_function(f"() => ({_EDITOR_STATE})().label !== {json.dumps(before['label'])}",
                                       timeout=EDIT_TIMEOUT_S * 1000, polling=250)
                page.wait_for_timeout(500)  # let the images arrive after the label
                after = page.evaluate(_EDITOR_STATE)
                changed = _turn_and_reslice(page)
                errors = page.evaluate(_ERRORS)
                body = page.inner_text("body")
            finally:
                page.screenshot(path=str(SCREENSHOT), full_page=False)
        finally:
            browser.close()
    print(f"\nbrowser test: run-all {t_run:.1f} s, total {time.monotonic() - t0:.1f} s; "
          f"label before {before['label']!r}, after {after['label']!r}")
    n_before = int(before["label"].split("#")[1].split(":")[0])
    n_after = int(after["label"].split("#")[1].split(":")[0])
    assert n_after == n_before + 1, f"one edit should give one detailization: {before['label']} -> {after['label']}"
    assert before["images"] and after["images"], "the editor's images were not found in the page"
    assert after["images"] != before["images"], "the editor's images did not change after the edit"
    print(f"3D view ({BACKEND}): pixels changed by the drag {changed['drag']:.1%} ({changed['drags']} drag(s)), "
          f"by the slice-axis control {changed['control']:.1%} (vs the dragged view {changed['control_vs_drag']:.1%}); "
          f"screenshots {', '.join(str(p) for p in SHOTS.values())}")
    assert changed["drag"] > MIN_CHANGED, f"dragging across the 3D view did not turn it: {changed}"
    assert changed["control"] > MIN_CHANGED, f"the slice-axis control did not change the 3D view: {changed}"
    assert not errors, f"error output in the notebook: {errors}"
    assert "Error displaying widget" not in body and "ValueError" not in body, "a widget or editor error is shown"


# ----------------------------------------------------------------------------- the 3D field view
def _png(data: bytes):
    import io

    import numpy as np
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=np.int16)


def changed_fraction(a, b, tol: int = 24) -> float:
    """Fraction of pixels whose colour moved by more than ``tol`` (sum over RGB) between two same-size images."""
    import numpy as np

    if a.shape != b.shape:
        return 1.0
    return float((np.abs(a - b).sum(-1) > tol).mean())


def _rendered_view(page, n_view: int, timeout_s: float = 60.0):
    """Wait for explorer view number ``n_view`` (its info label), its vtk.js canvas and a drawn, settled picture;
    -> (iframe locator, PNG bytes)."""
    explorer = page.locator(".artdeco-explorer").first
    explorer.scroll_into_view_if_needed()
    page.wait_for_function("n => [...document.querySelectorAll('.artdeco-explorer')].slice(0, 1)"
                           ".some(e => e.textContent.includes(`view #${n} `))", arg=n_view,
                           timeout=timeout_s * 1000, polling=250)
    frame = explorer.locator("iframe").first
    explorer.frame_locator("iframe").first.locator("canvas").first.wait_for(state="visible", timeout=timeout_s * 1000)
    t_end, last = time.monotonic() + timeout_s, None
    while time.monotonic() < t_end:  # drawn (not one flat colour) and the same twice in a row
        shot = frame.screenshot()
        img = _png(shot)
        if img.std() > 8 and last is not None and changed_fraction(img, last) == 0.0:
            return frame, shot
        last = img
        page.wait_for_timeout(400)
    raise AssertionError(f"the 3D view #{n_view} was not drawn within {timeout_s:.0f} s")


def _turn_and_reslice(page) -> dict:
    """Drag across the first explorer's 3D view, then click its slice-axis button "x"; save the three pictures."""
    frame, before = _rendered_view(page, 1)
    box = frame.bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    for tries in range(1, DRAG_TRIES + 1):  # vtk.js may bind its mouse handlers a moment after the first draw
        page.mouse.move(cx - box["width"] * 0.3, cy)
        page.mouse.down()
        page.mouse.move(cx + box["width"] * 0.3, cy + box["height"] * 0.1, steps=25)
        page.mouse.up()
        page.wait_for_timeout(600)
        dragged = frame.screenshot()
        if changed_fraction(_png(before), _png(dragged)) > MIN_CHANGED:
            break
        page.wait_for_timeout(1000)
    page.locator(".artdeco-explorer").first.locator("button.widget-toggle-button",
                                                    has_text=re.compile(r"^x$")).first.click()
    _, control = _rendered_view(page, 2)
    for name, data in (("before", before), ("dragged", dragged), ("control", control)):
        SHOTS[name].write_bytes(data)
    b, d, c = _png(before), _png(dragged), _png(control)
    return {"drag": changed_fraction(b, d), "control": changed_fraction(b, c),
            "control_vs_drag": changed_fraction(d, c), "drags": tries}
