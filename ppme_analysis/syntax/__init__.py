"""The ppme front end: grammar (``ppme.lark``), parser (text -> IR), printer (IR -> text).

    from ppme_analysis.syntax.parser import parse, parse_expr
    from ppme_analysis.syntax.printer import to_source, expr_to_source

The submodules are not imported here, so importing the package stays cheap.
"""
