"""The one entry point every tool uses: source text in, annotated IR and diagnostics out."""

from __future__ import annotations

from . import passes
from .passes import Context

# Where each tool stops in passes.PIPELINE.
STOP_LINT = "liveness"  # the accuracy pass runs in lint only when selected (it samples)
STOP_ALL = "accuracy"
STOP_COMPILE = "codegen"


def decode(data: bytes | str) -> tuple[str, list]:
    """Text of a file: UTF-8 (a BOM is dropped). Undecodable bytes give a P-diagnostic
    and are replaced, so the rest of the file is still checked."""
    from .passes.parse import decode_source

    return decode_source(data)


def check(
    source: bytes | str,
    path: str = "<string>",
    config: dict | None = None,
    stop_after: str = STOP_LINT,
    skip: tuple[str, ...] = (),
) -> Context:
    """Run the pipeline over one file's contents. Never raises on bad input."""
    text, early = decode(source)
    ctx = Context(source=text, path=path, config=dict(config or {}))
    for d in early:
        ctx.report(d)
    return passes.run(ctx, stop_after=stop_after, skip=skip)
