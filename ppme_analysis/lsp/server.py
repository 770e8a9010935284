"""``ppme-lsp``: the ppme language server (pygls 2, stdio).

It runs the linter's pipeline on every open document (``analysis.analyse``) and answers
from the result: diagnostics, hover, code actions, document symbols, definition,
references and property completion. The program is never executed.

Diagnostics are pushed (``textDocument/publishDiagnostics``) on open, save and, debounced,
on change; a client that supports pull diagnostics (``textDocument/diagnostic``) gets
those instead, never both. Analyses run one at a time in a worker thread so the server
keeps reading messages while a big file is checked; a result whose document changed in the
meantime is dropped, and the newer text is analysed next.

Settings: ``[tool.ppme.lint]`` of the nearest pyproject.toml (as ``ppme-lint``), re-read
when the client reports a pyproject.toml change (``workspace/didChangeWatchedFiles``).
``initializationOptions`` may set ``{"debounce": seconds}`` (default 0.05) and
``{"showInfo": true}`` (report info findings, as ``ppme-lint --show-info``).
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import gc
import logging
import os
import sys
import threading

from lsprotocol import types as lsp
from pygls.lsp.server import LanguageServer
from pygls.uris import to_fs_path

from .. import __version__
from ..config import ConfigError, ConfigResolver, LintConfig
from . import analysis as A
from .positions import UTF16

log = logging.getLogger("ppme-lsp")

DEFAULT_DEBOUNCE = 0.05  # seconds without typing before a change is analysed
PYPROJECT = "pyproject.toml"


class PpmeLanguageServer(LanguageServer):
    def __init__(self):
        super().__init__("ppme-lsp", __version__, text_document_sync_kind=lsp.TextDocumentSyncKind.Incremental)
        self.debounce = DEFAULT_DEBOUNCE
        self.pull = False  # the client pulls diagnostics (textDocument/diagnostic)
        self.refresh_support = False
        self.encoding = UTF16
        self.resolver = ConfigResolver()
        self.config_generation = 0  # bumped when a pyproject.toml changes
        self.analyses: dict[str, A.Analysis] = {}  # uri -> latest analysis
        self.last_good: dict[str, A.Analysis] = {}  # uri -> latest with a symbol table
        self.timers: dict[str, asyncio.TimerHandle] = {}
        self.running: dict[str, asyncio.Future] = {}
        self.worker = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="ppme-analysis")
        self.lock = threading.Lock()
        self.shown_config_errors: set[str] = set()
        self.validated: set[int] = set()  # ids of the configs whose selectors were checked
        self.show_info = False  # initializationOptions "showInfo": as ppme-lint --show-info
        self.loop: asyncio.AbstractEventLoop | None = None
        # main() sets this in the server process: the cyclic garbage collector runs once
        # after each analysis has been answered instead of in the middle of the next one
        self.collect_after_analysis = False
        self.collect_pending = False

    # ---- settings
    def settings(self, path: str):
        """``ppme-lint``'s settings for a path; a broken pyproject.toml is shown once and
        the defaults are used, so the editor keeps working."""
        from ..cli.lint import settings_for, validate

        where = path if path not in ("-", "") else os.path.join(os.getcwd(), "untitled.ppme")
        try:
            cfg = self.resolver.for_path(where)
            if id(cfg) not in self.validated:  # as ppme-lint: unknown selectors are errors
                selectors = list(cfg.select or ()) + list(cfg.extend_select) + list(cfg.ignore)
                for codes in cfg.per_file_ignores.values():
                    selectors += codes
                if selectors:
                    validate(selectors, str(cfg.source or "configuration"))
                self.validated.add(id(cfg))
            return settings_for(path, cfg, show_info=self.show_info)
        except ConfigError as e:
            message = str(e)
            if message not in self.shown_config_errors:
                self.shown_config_errors.add(message)
                self.notify_user(f"ppme-lsp: {message} (using the default settings)")
            return settings_for(path, LintConfig(), show_info=self.show_info)

    def notify_user(self, message: str) -> None:
        """window/showMessage, from whichever thread (settings are read in the worker)."""
        params = lsp.ShowMessageParams(type=lsp.MessageType.Error, message=message)
        if self.loop is not None and threading.current_thread() is not threading.main_thread():
            self.loop.call_soon_threadsafe(self.window_show_message, params)
        else:
            self.window_show_message(params)

    def reload_config(self) -> None:
        self.resolver = ConfigResolver()
        self.validated.clear()
        self.config_generation += 1
        self.shown_config_errors.clear()
        self.analyses.clear()

    # ---- analysis
    def document(self, uri: str):
        return self.workspace.get_text_document(uri)

    def path_of(self, uri: str) -> str:
        try:
            return to_fs_path(uri) or uri
        except Exception:  # noqa: BLE001 - an unusual URI scheme: lint it as a name only
            return uri

    def _key(self, doc) -> tuple:
        return (doc.version, self.config_generation)

    def current(self, uri: str) -> A.Analysis | None:
        doc = self.document(uri)
        a = self.analyses.get(uri)
        if a is not None and a.version == self._key(doc) and a.text == doc.source:
            return a
        return None

    def locked(self, fn, *args):
        with self.lock:
            return fn(*args)

    def _run(self, text: str, path: str, key) -> A.Analysis:
        with self.lock:  # one analysis at a time: the passes share caches
            return A.analyse(text, path, self.settings(path), version=key, encoding=self.encoding)

    def _store(self, uri: str, a: A.Analysis) -> A.Analysis:
        self._schedule_collect()
        doc = self.document(uri)
        if a.version == self._key(doc) and a.text == doc.source:
            self.analyses[uri] = a
            if a.table is not None and a.program is not None and not any(
                    d.code.startswith("P") for d in a.diagnostics):
                self.last_good[uri] = a
        return a

    # ---- garbage (see manage_garbage_collection)
    def _schedule_collect(self) -> None:
        if not self.collect_after_analysis or self.collect_pending:
            return
        self.collect_pending = True
        # after the answer: a push is sent in this same step of the event loop, a pulled
        # report by pygls right after the handler returns
        loop = asyncio.get_running_loop()
        loop.call_later(0.01, lambda: loop.run_in_executor(self.worker, self._collect))

    def _collect(self) -> None:
        with self.lock:  # in the worker, between analyses
            self.collect_pending = False
            gc.collect()

    async def analyse_async(self, uri: str) -> A.Analysis:
        """The analysis of the document's current text, computed in the worker thread (one
        at a time) unless cached. It is kept only if the text is still current."""
        a = self.current(uri)
        if a is not None:
            return a
        doc = self.document(uri)
        text, key = doc.source, self._key(doc)
        loop = asyncio.get_running_loop()
        a = await loop.run_in_executor(self.worker, self._run, text, self.path_of(uri), key)
        return self._store(uri, a)

    # ---- push diagnostics
    def schedule(self, uri: str, delay: float) -> None:
        if self.pull:
            return
        old = self.timers.pop(uri, None)
        if old is not None:
            old.cancel()
        loop = asyncio.get_running_loop()
        if delay <= 0:
            self._start_publish(uri)
        else:
            self.timers[uri] = loop.call_later(delay, self._start_publish, uri)

    def _start_publish(self, uri: str) -> None:
        self.timers.pop(uri, None)
        running = self.running.get(uri)
        if running is not None and not running.done():
            # The running analysis is of an older text; publish once it ends, then redo.
            running.add_done_callback(lambda _f: self.schedule(uri, 0))
            return
        self.running[uri] = asyncio.ensure_future(self._publish(uri))

    async def _publish(self, uri: str) -> None:
        try:
            if uri not in self.workspace.text_documents:
                return
            doc = self.document(uri)
            a = await self.analyse_async(uri)
            if a is None or uri not in self.workspace.text_documents:
                return
            doc = self.document(uri)
            if a.text != doc.source:  # typed on meanwhile: a newer publish is scheduled
                return
            self.text_document_publish_diagnostics(lsp.PublishDiagnosticsParams(
                uri=uri, version=doc.version, diagnostics=A.lsp_diagnostics(a)))
        except Exception:  # noqa: BLE001 - never let one document stop the server
            log.exception("analysing %s failed", uri)


server = PpmeLanguageServer()


def _loop_running() -> bool:
    try:
        asyncio.get_running_loop()
        return True
    except RuntimeError:
        return False


def _guard(fn):
    """Request handlers log and give an empty answer on an unexpected error: the editor
    must never lose its language server to one odd document."""
    import functools

    @functools.wraps(fn)
    async def wrapper(ls, params):
        try:
            return await fn(ls, params)
        except Exception:  # noqa: BLE001
            log.exception("%s failed", fn.__name__)
            return None

    return wrapper


# ------------------------------------------------------------------ lifecycle


@server.feature(lsp.INITIALIZE)
def initialize(ls: PpmeLanguageServer, params: lsp.InitializeParams):
    caps = params.capabilities
    td = caps.text_document
    ls.pull = td is not None and td.diagnostic is not None
    ws = caps.workspace
    ls.refresh_support = bool(ws and ws.diagnostics and ws.diagnostics.refresh_support)
    ls.encoding = str(ls.workspace.position_encoding or UTF16)
    opts = params.initialization_options
    if isinstance(opts, dict) and isinstance(opts.get("debounce"), (int, float)):
        ls.debounce = max(0.0, float(opts["debounce"]))
    if isinstance(opts, dict) and isinstance(opts.get("showInfo"), bool):
        ls.show_info = opts["showInfo"]
    ls.loop = asyncio.get_running_loop() if _loop_running() else None


@server.feature(lsp.INITIALIZED)
async def initialized(ls: PpmeLanguageServer, params: lsp.InitializedParams):
    ws = ls.client_capabilities.workspace
    dyn = ws.did_change_watched_files if ws is not None else None
    if dyn is not None and dyn.dynamic_registration:
        try:
            await ls.client_register_capability_async(lsp.RegistrationParams(registrations=[
                lsp.Registration(
                    id="ppme-pyproject-watcher",
                    method=lsp.WORKSPACE_DID_CHANGE_WATCHED_FILES,
                    register_options=lsp.DidChangeWatchedFilesRegistrationOptions(
                        watchers=[lsp.FileSystemWatcher(glob_pattern="**/" + PYPROJECT)]),
                )]))
        except Exception:  # noqa: BLE001 - a client that refuses: it may still notify us
            log.info("client did not register the pyproject.toml watcher")


@server.feature(lsp.SHUTDOWN)
def shutdown(ls: PpmeLanguageServer, params):
    for t in ls.timers.values():
        t.cancel()
    ls.timers.clear()
    ls.worker.shutdown(wait=False, cancel_futures=True)


# ------------------------------------------------------------------ documents


@server.feature(lsp.TEXT_DOCUMENT_DID_OPEN)
def did_open(ls: PpmeLanguageServer, params: lsp.DidOpenTextDocumentParams):
    ls.schedule(params.text_document.uri, 0)


@server.feature(lsp.TEXT_DOCUMENT_DID_CHANGE)
def did_change(ls: PpmeLanguageServer, params: lsp.DidChangeTextDocumentParams):
    ls.schedule(params.text_document.uri, ls.debounce)


@server.feature(lsp.TEXT_DOCUMENT_DID_SAVE)
def did_save(ls: PpmeLanguageServer, params: lsp.DidSaveTextDocumentParams):
    ls.schedule(params.text_document.uri, 0)


@server.feature(lsp.TEXT_DOCUMENT_DID_CLOSE)
def did_close(ls: PpmeLanguageServer, params: lsp.DidCloseTextDocumentParams):
    uri = params.text_document.uri
    t = ls.timers.pop(uri, None)
    if t is not None:
        t.cancel()
    ls.analyses.pop(uri, None)
    ls.last_good.pop(uri, None)
    ls.running.pop(uri, None)
    if not ls.pull:
        ls.text_document_publish_diagnostics(lsp.PublishDiagnosticsParams(uri=uri, diagnostics=[]))


@server.feature(lsp.WORKSPACE_DID_CHANGE_WATCHED_FILES)
def did_change_watched_files(ls: PpmeLanguageServer, params: lsp.DidChangeWatchedFilesParams):
    if not any(c.uri.rstrip("/").endswith("/" + PYPROJECT) or c.uri == PYPROJECT for c in params.changes):
        return
    ls.reload_config()
    if ls.pull:
        if ls.refresh_support:
            ls.workspace_diagnostic_refresh(None)
    else:
        for uri in list(ls.workspace.text_documents):
            ls.schedule(uri, 0)


# ------------------------------------------------------------------ pull diagnostics


@server.feature(lsp.TEXT_DOCUMENT_DIAGNOSTIC,
                lsp.DiagnosticOptions(identifier="ppme", inter_file_dependencies=False,
                                      workspace_diagnostics=False))
async def pull_diagnostics(ls: PpmeLanguageServer, params: lsp.DocumentDiagnosticParams):
    uri = params.text_document.uri
    for _ in range(20):  # the text may change while it is analysed: analyse the new one
        a = await ls.analyse_async(uri)
        if ls.current(uri) is a:
            break
    result_id = f"{a.version[1]}:{a.version[0]}:{hash(a.text) & 0xFFFFFFFF:x}"
    if params.previous_result_id == result_id:
        return lsp.RelatedUnchangedDocumentDiagnosticReport(result_id=result_id)
    return lsp.RelatedFullDocumentDiagnosticReport(items=A.lsp_diagnostics(a), result_id=result_id)


# ------------------------------------------------------------------ requests


async def _at(ls: PpmeLanguageServer, uri: str, pos: lsp.Position) -> tuple[A.Analysis, int, int]:
    # Analysed in the worker (or taken from the cache): the server keeps reading messages
    # while a big file is checked. The text is the one the request was made against.
    a = await ls.analyse_async(uri)
    line, col = a.linemap.ppme_position(pos)
    return a, line, col


@server.feature(lsp.TEXT_DOCUMENT_HOVER)
@_guard
async def hover(ls: PpmeLanguageServer, params: lsp.HoverParams):
    a, line, col = await _at(ls, params.text_document.uri, params.position)
    return A.hover(a, line, col)


@server.feature(lsp.TEXT_DOCUMENT_CODE_ACTION,
                lsp.CodeActionOptions(code_action_kinds=[lsp.CodeActionKind.QuickFix, A.FIX_ALL_KIND]))
@_guard
async def code_action(ls: PpmeLanguageServer, params: lsp.CodeActionParams):
    uri = params.text_document.uri
    a = await ls.analyse_async(uri)
    settings = ls.settings(a.path)
    loop = asyncio.get_running_loop()
    # "Fix all" re-lints after each round of fixes: in the worker too.
    return await loop.run_in_executor(ls.worker, ls.locked, A.code_actions, a, uri, params.range,
                                      params.context.only, settings)


@server.feature(lsp.TEXT_DOCUMENT_DOCUMENT_SYMBOL)
@_guard
async def document_symbol(ls: PpmeLanguageServer, params: lsp.DocumentSymbolParams):
    return A.document_symbols(await ls.analyse_async(params.text_document.uri))


@server.feature(lsp.TEXT_DOCUMENT_DEFINITION)
@_guard
async def definition(ls: PpmeLanguageServer, params: lsp.DefinitionParams):
    a, line, col = await _at(ls, params.text_document.uri, params.position)
    return A.definition(a, params.text_document.uri, line, col)


@server.feature(lsp.TEXT_DOCUMENT_REFERENCES)
@_guard
async def references(ls: PpmeLanguageServer, params: lsp.ReferenceParams):
    a, line, col = await _at(ls, params.text_document.uri, params.position)
    return A.references(a, params.text_document.uri, line, col, params.context.include_declaration)


@server.feature(lsp.TEXT_DOCUMENT_COMPLETION, lsp.CompletionOptions(trigger_characters=["."]))
@_guard
async def completion(ls: PpmeLanguageServer, params: lsp.CompletionParams):
    uri = params.text_document.uri
    a, line, col = await _at(ls, uri, params.position)
    items = A.completion(a, line, col, ls.last_good.get(uri))
    return lsp.CompletionList(is_incomplete=False, items=items)


# ------------------------------------------------------------------ entry point


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="ppme-lsp", description="The ppme language server (LSP over stdio).")
    ap.add_argument("--version", action="version", version=f"ppme-lsp {__version__}")
    ap.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                    help="what is logged to standard error (default WARNING)")
    args = ap.parse_args(argv)
    logging.basicConfig(stream=sys.stderr, level=getattr(logging, args.log_level),
                        format="ppme-lsp %(levelname)s %(name)s: %(message)s")
    manage_garbage_collection(server)
    server.start_io()
    return 0


# The cyclic garbage collector in the server process. An analysis leaves the previous one's
# IR behind as cyclic garbage (nodes and the annotations pointing back at them), which only
# the collector frees, and allocates some hundred thousand objects of its own. Left to its
# thresholds, the collector runs in the middle of the next analysis, and now and then walks
# the whole heap there (modules, grammar and unit tables too): 40 to 260 ms of a 2,000-line
# file's analysis. In the server process the automatic collector is off; one collection
# runs in the worker after each analysis has been answered (between keystrokes, before the
# next analysis, which waits for it), and what the server holds for good is loaded first
# and frozen out of the collections (gc.freeze).
def manage_garbage_collection(ls: PpmeLanguageServer) -> None:
    """Load what every analysis uses (passes, grammar), freeze it, and switch the server
    to one collection after each analysis."""
    from .. import passes, pipeline

    passes.load_all()
    pipeline.check("module warm_up\n", "<warm-up>")
    gc.collect()
    gc.freeze()
    gc.disable()
    ls.collect_after_analysis = True


if __name__ == "__main__":
    sys.exit(main())
