"""``ppme-lsp``, the language server: ``server`` (pygls wiring), ``analysis`` (answers from
one run of the linter's pipeline), ``positions`` (ppme spans <-> LSP positions)."""
