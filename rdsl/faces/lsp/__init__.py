"""`rdsl lsp`: a language server for game files (docs/lsp.md).

`analysis` knows the game (diagnostics, names, hover, completion, rename) and needs no LSP library;
`server` and `features` speak the protocol with pygls. Importing this package imports neither.
"""

from __future__ import annotations


def run(args) -> int:
    """The face's entry (rdsl/cli.py): serve over stdio until the editor says exit."""
    try:
        from rdsl.faces.lsp.features import run as serve
    except ImportError as e:
        if (e.name or "").split(".")[0] not in ("pygls", "lsprotocol", "cattrs", "attrs"):
            raise
        import sys

        print(f"rdsl lsp needs pygls and lsprotocol: pip install 'rdsl[lsp]' ({e})", file=sys.stderr)
        return 1
    return serve(args)
