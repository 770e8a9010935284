import sys, pathlib, pytest, pytest_lsp
from lsprotocol import types as lsp
from pytest_lsp import ClientServerConfig, LanguageClient, client_capabilities

EX = pathlib.Path("/work/main/examples")

@pytest_lsp.fixture(config=ClientServerConfig(server_command=[sys.executable, "-m", "ppme_analysis.lsp.server"]))
async def client(lsp_client: LanguageClient):
    await lsp_client.initialize_session(lsp.InitializeParams(capabilities=client_capabilities("neovim@v0.9.1")))
    yield
    await lsp_client.shutdown_session()

@pytest.mark.asyncio
async def test_open(client: LanguageClient):
    path = EX / "bad" / "U014_unit-inferred.ppme"
    uri = path.as_uri()
    client.text_document_did_open(lsp.DidOpenTextDocumentParams(lsp.TextDocumentItem(uri=uri, language_id="ppme", version=1, text=path.read_text())))
    await client.wait_for_notification(lsp.TEXT_DOCUMENT_PUBLISH_DIAGNOSTICS)
    print(client.diagnostics[uri])
    h = await client.text_document_hover_async(lsp.HoverParams(lsp.TextDocumentIdentifier(uri), lsp.Position(5, 7)))
    print(h)
    ca = await client.text_document_code_action_async(lsp.CodeActionParams(lsp.TextDocumentIdentifier(uri), lsp.Range(lsp.Position(5,0), lsp.Position(5,10)), lsp.CodeActionContext(diagnostics=[])))
    print(ca)
    print(await client.text_document_document_symbol_async(lsp.DocumentSymbolParams(lsp.TextDocumentIdentifier(uri))))
