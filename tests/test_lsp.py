"""ppme-lsp end to end: a real server process over stdio, driven by pytest-lsp.

Expected values come from elsewhere than the server: diagnostics from ``ppme-lint``'s own
``lint_source`` with ranges converted here by encoding the line prefix (UTF-16 / UTF-8),
references from a word search of the source, fixes checked by linting the edited text.
"""

from __future__ import annotations

import asyncio
import pathlib
import random
import re
import sys

import pytest
import pytest_lsp
from lsprotocol import types as lsp
from pytest_lsp import ClientServerConfig, LanguageClient, client_capabilities
from pytest_lsp.client import DEFAULT_CLIENT_FEATURES, default_converter, register_lsp_features

from ppme_analysis.cli.lint import fix_source, lint_source, settings_for
from ppme_analysis.diagnostics import RULES

pytestmark = pytest.mark.asyncio(loop_scope="module")

ROOT = pathlib.Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
DEM = EXAMPLES / "dem_avalanche.ppme"
SERVER = [sys.executable, "-m", "ppme_analysis.lsp.server"]
TIMEOUT = 60.0


# ------------------------------------------------------------------ client plumbing


def _recording_client() -> LanguageClient:
    """pytest-lsp's client, keeping every publishDiagnostics (with its version)."""
    client = LanguageClient(converter_factory=default_converter)
    client.published = []

    def on_publish(c: LanguageClient, params: lsp.PublishDiagnosticsParams):
        c.diagnostics[params.uri] = params.diagnostics
        c.published.append(params)

    features = dict(DEFAULT_CLIENT_FEATURES)
    features[lsp.TEXT_DOCUMENT_PUBLISH_DIAGNOSTICS] = on_publish
    register_lsp_features(client, features)
    return client


@pytest_lsp.fixture(scope="module", config=ClientServerConfig(server_command=SERVER, client_factory=_recording_client))
async def push(lsp_client: LanguageClient):
    """A client without pull diagnostics (Neovim 0.9), positions in UTF-16."""
    await lsp_client.initialize_session(lsp.InitializeParams(
        capabilities=client_capabilities("neovim@v0.9.1"),
        initialization_options={"debounce": 0.1}))
    yield
    await lsp_client.shutdown_session()


@pytest_lsp.fixture(scope="module", config=ClientServerConfig(server_command=SERVER, client_factory=_recording_client))
async def pull(lsp_client: LanguageClient):
    """Neovim 0.11: pulls diagnostics and prefers UTF-8 positions; here it also accepts
    workspace/diagnostic/refresh."""
    caps = client_capabilities("neovim@v0.11.0")
    caps.workspace.diagnostics = lsp.DiagnosticWorkspaceClientCapabilities(refresh_support=True)
    await lsp_client.initialize_session(lsp.InitializeParams(capabilities=caps))
    yield
    await lsp_client.shutdown_session()


_versions: dict[str, int] = {}


def open_doc(client: LanguageClient, path: pathlib.Path, text: str | None = None) -> str:
    uri = path.as_uri()
    _versions[uri] = 1
    client.text_document_did_open(lsp.DidOpenTextDocumentParams(lsp.TextDocumentItem(
        uri=uri, language_id="ppme", version=1, text=path.read_text(encoding="utf-8") if text is None else text)))
    return uri


def change(client: LanguageClient, uri: str, changes) -> int:
    _versions[uri] += 1
    client.text_document_did_change(lsp.DidChangeTextDocumentParams(
        lsp.VersionedTextDocumentIdentifier(uri=uri, version=_versions[uri]), changes))
    return _versions[uri]


def replace_all(client: LanguageClient, uri: str, text: str) -> int:
    return change(client, uri, [lsp.TextDocumentContentChangeWholeDocument(text=text)])


async def published(client: LanguageClient, uri: str, version: int, timeout: float = TIMEOUT):
    """The diagnostics published for this version of the document."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while loop.time() < deadline:
        for p in reversed(client.published):
            if p.uri == uri and p.version == version:
                return list(p.diagnostics)
        await asyncio.sleep(0.01)
    raise AssertionError(f"no diagnostics for {uri} version {version} within {timeout} s")


def units(text: str, encoding: str) -> int:
    if encoding == "utf-8":
        return len(text.encode("utf-8"))
    return len(text.encode("utf-16-le")) // 2


def expected(text: str, path: pathlib.Path, encoding: str = "utf-16") -> list[tuple]:
    """What ppme-lint reports, as (code, message, start line, start char, end line, end char)."""
    lines = text.split("\n")
    out = []
    for d in lint_source(text, str(path), settings_for(str(path))).diagnostics:
        s = d.span
        out.append((d.code, d.message, s.line - 1, units(lines[s.line - 1][: s.col - 1], encoding),
                    s.end_line - 1, units(lines[s.end_line - 1][: s.end_col - 1], encoding)))
    return sorted(out)


def got(diags) -> list[tuple]:
    return sorted((d.code, d.message, d.range.start.line, d.range.start.character,
                   d.range.end.line, d.range.end.character) for d in diags)


def apply_lsp_edits(text: str, edits, encoding: str = "utf-16") -> str:
    """Apply LSP text edits (positions in the client's encoding), last first."""
    lines = text.split("\n")

    def offset(pos: lsp.Position) -> int:
        line = lines[pos.line]
        i, seen = 0, 0
        while i < len(line) and seen < pos.character:
            seen += units(line[i], encoding)
            i += 1
        return sum(len(l) + 1 for l in lines[: pos.line]) + i

    spans = sorted(((offset(e.range.start), offset(e.range.end), e.new_text) for e in edits), reverse=True)
    for a, b, new in spans:
        text = text[:a] + new + text[b:]
    return text


def doc_id(uri: str) -> lsp.TextDocumentIdentifier:
    return lsp.TextDocumentIdentifier(uri=uri)


def position_of(text: str, needle: str, occurrence: int = 0, offset: int = 0, encoding: str = "utf-16") -> lsp.Position:
    idx = -1
    for _ in range(occurrence + 1):
        idx = text.index(needle, idx + 1)
    idx += offset
    line = text.count("\n", 0, idx)
    start = text.rfind("\n", 0, idx) + 1
    return lsp.Position(line, units(text[start:idx], encoding))


# ------------------------------------------------------------------ push diagnostics


async def test_open_publishes_the_linters_findings(push: LanguageClient):
    path = EXAMPLES / "bad" / "L002_unused-param.ppme"
    uri = open_doc(push, path)
    diags = await published(push, uri, 1)
    want = expected(path.read_text(encoding="utf-8"), path)
    assert [w[0] for w in want] == ["L002"]
    assert got(diags) == want
    assert diags[0].source == "ppme" and diags[0].severity == lsp.DiagnosticSeverity.Warning


async def test_non_ascii_columns_are_utf16(push: LanguageClient, tmp_path):
    # The unit error sits after γn and ∇² on its line: code-point and UTF-16 columns agree
    # for these, so also put a character outside the BMP before the span.
    text = DEM.read_text(encoding="utf-8").replace('"normal viscoelastic constant"', '"𝛾 normal"')
    text = text.replace("param γn: [1/s] = 3.401", "param γn: [1/s] = 3.401 [m]")
    path = tmp_path / "dem_units.ppme"
    path.write_text(text, encoding="utf-8")
    uri = open_doc(push, path, text)
    diags = await published(push, uri, 1)
    want = expected(text, path)
    assert want and got(diags) == want
    line = text.split("\n")[diags[0].range.start.line]
    assert any(ord(c) > 0x7F for c in line[: 40])


async def test_incremental_change_debounced_and_recovery(push: LanguageClient, tmp_path):
    text = DEM.read_text(encoding="utf-8")
    path = tmp_path / "dem_edit.ppme"
    path.write_text(text, encoding="utf-8")
    uri = open_doc(push, path, text)
    assert await published(push, uri, 1) == []
    # Type "2 R" -> "2 R +" one character at a time after `let δ = 2 R - r`: a broken line.
    pos = position_of(text, "let δ = 2 R - r", offset=len("let δ = 2 R - r"))
    versions = []
    for ch in " + ":
        versions.append(change(push, uri, [lsp.TextDocumentContentChangePartial(
            range=lsp.Range(pos, pos), text=ch)]))
        pos = lsp.Position(pos.line, pos.character + 1)
    broken = text.replace("let δ = 2 R - r", "let δ = 2 R - r + ")
    diags = await published(push, uri, versions[-1])
    assert got(diags) == expected(broken, path)
    assert any(d.code.startswith("P") for d in diags)
    # Debounced: the intermediate versions, typed faster than the debounce, are not all analysed.
    assert len([p for p in push.published if p.uri == uri and p.version in versions]) < len(versions)
    # Delete what was typed: the file is valid again and the findings go away.
    start = position_of(broken, "let δ = 2 R - r + ", offset=len("let δ = 2 R - r"))
    v = change(push, uri, [lsp.TextDocumentContentChangePartial(
        range=lsp.Range(start, lsp.Position(start.line, start.character + 3)), text="")])
    assert await published(push, uri, v) == []


async def test_save_publishes(push: LanguageClient, tmp_path):
    path = EXAMPLES / "bad" / "L005_unused-local.ppme"
    uri = open_doc(push, path)
    await published(push, uri, 1)
    n = len(push.published)
    push.text_document_did_save(lsp.DidSaveTextDocumentParams(doc_id(uri)))
    loop = asyncio.get_running_loop()
    deadline = loop.time() + TIMEOUT
    while len([p for p in push.published[n:] if p.uri == uri]) == 0 and loop.time() < deadline:
        await asyncio.sleep(0.01)
    after = [p for p in push.published[n:] if p.uri == uri]
    assert after and got(after[-1].diagnostics) == expected(path.read_text(encoding="utf-8"), path)


async def test_noqa_and_pyproject_and_reload(push: LanguageClient, tmp_path):
    project = tmp_path / "proj"
    project.mkdir()
    pyproject = project / "pyproject.toml"
    pyproject.write_text('[tool.ppme.lint]\nignore = ["L002"]\n', encoding="utf-8")
    source = (EXAMPLES / "bad" / "L002_unused-param.ppme").read_text(encoding="utf-8")
    # A second unused param, silenced by noqa on its line.
    source = source.replace("param dt: [s] = 1", "param dt: [s] = 1\nparam Dw: [1] = 2  # noqa: L002")
    path = project / "two.ppme"
    path.write_text(source, encoding="utf-8")
    uri = open_doc(push, path, source)
    assert await published(push, uri, 1) == []
    # The project stops ignoring L002: after the watched-file notification, Dv is reported
    # (Dw stays silenced by its noqa).
    pyproject.write_text('[tool.ppme.lint]\nignore = []\n', encoding="utf-8")
    n = len(push.published)
    push.workspace_did_change_watched_files(lsp.DidChangeWatchedFilesParams(changes=[
        lsp.FileEvent(uri=pyproject.as_uri(), type=lsp.FileChangeType.Changed)]))
    loop = asyncio.get_running_loop()
    deadline = loop.time() + TIMEOUT
    while loop.time() < deadline and not any(p.uri == uri for p in push.published[n:]):
        await asyncio.sleep(0.01)
    diags = [p for p in push.published[n:] if p.uri == uri][-1].diagnostics
    assert [(d.code, d.range.start.line) for d in diags] == [("L002", 3)]
    assert got(diags) == expected(source, path)


async def test_broken_pyproject_is_shown_and_defaults_used(push: LanguageClient, tmp_path):
    project = tmp_path / "broken"
    project.mkdir()
    (project / "pyproject.toml").write_text('[tool.ppme.lint]\nignore = ["NOPE1"]\n', encoding="utf-8")
    text = (EXAMPLES / "bad" / "L002_unused-param.ppme").read_text(encoding="utf-8")
    path = project / "l002.ppme"
    path.write_text(text, encoding="utf-8")
    uri = open_doc(push, path, text)
    diags = await published(push, uri, 1)
    assert [d.code for d in diags] == ["L002"]  # the default selection
    assert any("NOPE1" in m.message and m.type == lsp.MessageType.Error for m in push.messages)


# ------------------------------------------------------------------ hover


async def test_hover_name_expression_and_rule_doc(push: LanguageClient, tmp_path):
    text = DEM.read_text(encoding="utf-8")
    uri = open_doc(push, DEM, text)
    await published(push, uri, 1)
    # The declaration of γn: its unit.
    h = await push.text_document_hover_async(lsp.HoverParams(doc_id(uri), position_of(text, "γn", offset=1)))
    assert "[1/s]" in h.contents.value and "parameter" in h.contents.value
    # `kn δ` inside Fn: stiffness times length is a force; hovering `δ` shows a length.
    p = position_of(text, "kn δ n", offset=3)
    h = await push.text_document_hover_async(lsp.HoverParams(doc_id(uri), p))
    assert "[m]" in h.contents.value and "local variable" in h.contents.value
    # On the `-` of `kn δ n - γn meff vn`: the difference, a force (kg/s^2 * m = kg m/s^2),
    # and its type (a vector, since n is one).
    p = position_of(text, "kn δ n - γn", offset=len("kn δ n "))
    h = await push.text_document_hover_async(lsp.HoverParams(doc_id(uri), p))
    assert "kn δ n - γn meff vn" in h.contents.value, h.contents.value
    assert "[kg m/s^2]" in h.contents.value and "vector" in h.contents.value

    # On a diagnostic: the rule's documentation.
    bad = EXAMPLES / "bad" / "U001_silbert-gamma-n-wrong-unit.ppme"
    btext = bad.read_text(encoding="utf-8")
    buri = open_doc(push, bad, btext)
    diags = await published(push, buri, 1)
    d = next(d for d in diags if d.code == "U001")
    h = await push.text_document_hover_async(lsp.HoverParams(doc_id(buri), d.range.start))
    first_doc_line = next(l.strip() for l in RULES["U001"].doc.splitlines() if l.strip())
    assert "U001" in h.contents.value and first_doc_line in h.contents.value
    assert d.message in h.contents.value


# ------------------------------------------------------------------ code actions


async def test_quick_fix_applied_and_rechecked(push: LanguageClient, tmp_path):
    path = tmp_path / "l002.ppme"
    text = (EXAMPLES / "bad" / "L002_unused-param.ppme").read_text(encoding="utf-8")
    path.write_text(text, encoding="utf-8")
    uri = open_doc(push, path, text)
    diags = await published(push, uri, 1)
    actions = await push.text_document_code_action_async(lsp.CodeActionParams(
        doc_id(uri), diags[0].range, lsp.CodeActionContext(diagnostics=diags)))
    fix = next(a for a in actions if a.kind == lsp.CodeActionKind.QuickFix and "Remove" in a.title)
    new = apply_lsp_edits(text, fix.edit.changes[uri])
    assert "param Dv" not in new and "param Du" in new
    v = replace_all(push, uri, new)
    assert await published(push, uri, v) == []
    assert expected(new, path) == []
    # The noqa action silences the finding instead.
    noqa = next(a for a in actions if "noqa" in a.title)
    silenced = apply_lsp_edits(text, noqa.edit.changes[uri])
    assert "# noqa: L002" in silenced.split("\n")[3] or "L002" in silenced.split("\n")[3]
    v = replace_all(push, uri, silenced)
    assert await published(push, uri, v) == []


async def test_fix_all_equals_ppme_lint_fix(push: LanguageClient, tmp_path):
    project = tmp_path / "info"
    project.mkdir()
    (project / "pyproject.toml").write_text("[tool.ppme.lint]\nshow-info = true\n", encoding="utf-8")
    text = (EXAMPLES / "bad" / "U014_unit-inferred.ppme").read_text(encoding="utf-8")
    text = text.replace("param dt: [s]", "param unused1: [m] = 1\nparam dt: [s]")
    path = project / "u014.ppme"
    path.write_text(text, encoding="utf-8")
    uri = open_doc(push, path, text)
    diags = await published(push, uri, 1)
    assert {"U014", "L002"} <= {d.code for d in diags}
    actions = await push.text_document_code_action_async(lsp.CodeActionParams(
        doc_id(uri), lsp.Range(lsp.Position(0, 0), lsp.Position(0, 0)),
        lsp.CodeActionContext(diagnostics=[], only=["source.fixAll"])))
    assert [a.kind for a in actions] == ["source.fixAll.ppme"]
    new = apply_lsp_edits(text, actions[0].edit.changes[uri])
    _, want, n_fixed, _ = fix_source(text, str(path), settings_for(str(path)))
    assert new == want and n_fixed >= 2
    assert "param unused1" not in new and "[1/s]" in new.split("\n")[5]  # the inferred unit
    v = replace_all(push, uri, new)
    left = await published(push, uri, v)
    assert not {"U014", "L002"} & {d.code for d in left}


# ------------------------------------------------------------------ navigation


def _words(text: str, word: str) -> list[tuple[int, int]]:
    """Where ``word`` occurs as a name in code (comments and strings removed)."""
    out = []
    for i, line in enumerate(text.split("\n")):
        code = re.sub(r'"[^"]*"', lambda m: " " * len(m.group()), line)
        code = code.split("#", 1)[0]
        code = re.sub(r"\[[^\]]*\]", lambda m: " " * len(m.group()), code)  # units
        for m in re.finditer(rf"(?<![\w.]){re.escape(word)}(?!(?![⁰¹²³⁴⁵⁶⁷⁸⁹⁻])\w)", code):
            out.append((i, units(code[: m.start()], "utf-16")))
    return out


async def test_symbols_definition_references(push: LanguageClient):
    text = DEM.read_text(encoding="utf-8")
    uri = DEM.as_uri()
    if uri not in _versions:
        open_doc(push, DEM, text)
    symbols = await push.text_document_document_symbol_async(lsp.DocumentSymbolParams(doc_id(uri)))
    names = {s.name: s for s in symbols}
    for param in ("kn", "kt", "γn", "γt", "μ", "R", "m", "I", "meff", "g", "dt"):
        assert names[param].kind == lsp.SymbolKind.Constant
    assert names["grains"].kind == lsp.SymbolKind.Class
    assert [c.name for c in names["grains"].children] == ["v", "ω", "F", "T"]
    assert names["nb"].kind == lsp.SymbolKind.Struct and names["ut"].kind == lsp.SymbolKind.Variable
    assert names["γn"].selection_range.start == lsp.Position(5, 6)

    # Definition of kn from its use in Fn.
    use = position_of(text, "kn δ n")
    loc = await push.text_document_definition_async(lsp.DefinitionParams(doc_id(uri), use))
    loc = loc[0] if isinstance(loc, list) else loc
    assert loc.range.start == position_of(text, "kn:") and loc.uri == uri

    # References of R: every occurrence of the name R in code.
    refs = await push.text_document_references_async(lsp.ReferenceParams(
        text_document=doc_id(uri), position=position_of(text, "param R", offset=6),
        context=lsp.ReferenceContext(include_declaration=True)))
    assert sorted((r.range.start.line, r.range.start.character) for r in refs) == sorted(_words(text, "R"))


async def test_property_completion_while_typing(push: LanguageClient, tmp_path):
    text = DEM.read_text(encoding="utf-8")
    # A half-typed statement inside the neighbour loop: the timeloop does not parse.
    anchor = "            let rij = p.pos - q.pos\n"
    typed = text.replace(anchor, anchor + "            let w = p.\n", 1)
    path = tmp_path / "completion.ppme"
    path.write_text(text, encoding="utf-8")
    uri = open_doc(push, path, text)
    await published(push, uri, 1)
    v = replace_all(push, uri, typed)
    diags = await published(push, uri, v)
    assert any(d.code.startswith("P") for d in diags)
    pos = position_of(typed, "let w = p.", offset=len("let w = p."))
    res = await push.text_document_completion_async(lsp.CompletionParams(doc_id(uri), pos))
    assert sorted(i.label for i in res.items) == sorted(["v", "ω", "F", "T", "pos", "id"])
    # q ranges over grains and walls: only the properties both have.
    typed_q = text.replace(anchor, anchor + "            let w = q.\n", 1)
    v = replace_all(push, uri, typed_q)
    await published(push, uri, v)
    pos = position_of(typed_q, "let w = q.", offset=len("let w = q."))
    res = await push.text_document_completion_async(lsp.CompletionParams(doc_id(uri), pos))
    assert sorted(i.label for i in res.items) == sorted(["v", "ω", "pos", "id"])


# ------------------------------------------------------------------ robustness over stdio


async def test_prefixes_over_stdio_then_recovery(push: LanguageClient, tmp_path):
    """A sample of the prefix sweep over the real connection (the full sweep calls the
    analysis directly, tests/test_lsp_robustness.py); then the whole file again."""
    text = (EXAMPLES / "lennard_jones.ppme").read_text(encoding="utf-8")
    path = tmp_path / "lj.ppme"
    path.write_text(text, encoding="utf-8")
    uri = open_doc(push, path, "")
    await published(push, uri, 1)
    rnd = random.Random(11)
    for cut in sorted(rnd.sample(range(len(text)), 12)):
        v = replace_all(push, uri, text[:cut])
        diags = await published(push, uri, v)
        assert got(diags) == expected(text[:cut], path)
        assert all(d.code for d in diags)
    v = replace_all(push, uri, text)
    assert got(await published(push, uri, v)) == expected(text, path)


async def test_one_megabyte_file_bounded_time(push: LanguageClient, tmp_path):
    text = DEM.read_text(encoding="utf-8")
    big = text + ("# " + "x" * 77 + "\n") * 10000 + "x = = ( [\n" * 20000
    assert len(big.encode("utf-8")) > 1_000_000
    path = tmp_path / "big.ppme"
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    uri = open_doc(push, path, big)
    diags = await published(push, uri, 1, timeout=120)
    assert loop.time() - t0 < 120
    assert diags and all(d.code == "P001" for d in diags)
    # The server still answers afterwards.
    h = await push.text_document_hover_async(lsp.HoverParams(doc_id(uri), lsp.Position(5, 7)))
    assert h is not None and "[1/s]" in h.contents.value


async def test_answers_from_cache_while_a_big_file_is_analysed(push: LanguageClient, tmp_path):
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        from lsp_latency import generated_program
    finally:
        sys.path.remove(str(ROOT / "bench"))
    small = tmp_path / "small.ppme"
    text = DEM.read_text(encoding="utf-8")
    suri = open_doc(push, small, text)
    await published(push, suri, 1)
    buri = open_doc(push, tmp_path / "big2000.ppme", generated_program(2000))
    h = await push.text_document_hover_async(lsp.HoverParams(doc_id(suri), position_of(text, "γn", offset=1)))
    assert "[1/s]" in h.contents.value
    # The hover came back while the 2,000-line program was still being checked.
    assert not any(p.uri == buri for p in push.published)
    assert await published(push, buri, 1) == []


# ------------------------------------------------------------------ pull diagnostics


async def test_pull_diagnostics_utf8_and_never_pushed(pull: LanguageClient, tmp_path):
    text = DEM.read_text(encoding="utf-8").replace("param γn: [1/s] = 3.401", "param γn: [1/s] = 3.401 [m]")
    path = tmp_path / "pull.ppme"
    path.write_text(text, encoding="utf-8")
    uri = open_doc(pull, path, text)
    report = await pull.text_document_diagnostic_async(lsp.DocumentDiagnosticParams(doc_id(uri)))
    assert report.kind == "full"
    assert got(report.items) == expected(text, path, "utf-8")
    # Same text, same result id: unchanged.
    again = await pull.text_document_diagnostic_async(lsp.DocumentDiagnosticParams(
        doc_id(uri), previous_result_id=report.result_id))
    assert again.kind == "unchanged"
    # After a change the pull sees the new text.
    fixed = text.replace(" 3.401 [m]", " 3.401")
    change(pull, uri, [lsp.TextDocumentContentChangeWholeDocument(text=fixed)])
    report = await pull.text_document_diagnostic_async(lsp.DocumentDiagnosticParams(doc_id(uri)))
    assert report.kind == "full" and list(report.items) == []
    await asyncio.sleep(0.3)  # longer than the debounce: nothing may have been pushed
    assert [p for p in pull.published if p.uri == uri] == []


async def test_pull_client_is_asked_to_refresh_on_config_change(pull: LanguageClient, tmp_path):
    pyproject = tmp_path / "pyproject.toml"
    pyproject.write_text("[tool.ppme.lint]\nignore = []\n", encoding="utf-8")
    text = (EXAMPLES / "bad" / "L002_unused-param.ppme").read_text(encoding="utf-8")
    path = tmp_path / "l002.ppme"
    path.write_text(text, encoding="utf-8")
    uri = open_doc(pull, path, text)
    report = await pull.text_document_diagnostic_async(lsp.DocumentDiagnosticParams(doc_id(uri)))
    assert [d.code for d in report.items] == ["L002"]
    pyproject.write_text('[tool.ppme.lint]\nignore = ["L"]\n', encoding="utf-8")
    before = pull.diagnostic_refresh_count
    pull.workspace_did_change_watched_files(lsp.DidChangeWatchedFilesParams(changes=[
        lsp.FileEvent(uri=pyproject.as_uri(), type=lsp.FileChangeType.Changed)]))
    loop = asyncio.get_running_loop()
    deadline = loop.time() + TIMEOUT
    while pull.diagnostic_refresh_count == before and loop.time() < deadline:
        await asyncio.sleep(0.01)
    assert pull.diagnostic_refresh_count == before + 1
    report2 = await pull.text_document_diagnostic_async(lsp.DocumentDiagnosticParams(
        doc_id(uri), previous_result_id=report.result_id))
    assert report2.kind == "full" and list(report2.items) == []
