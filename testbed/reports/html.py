"""HTML pieces of the report: escaping, inline images, JSON for ``<script>`` blocks."""

from __future__ import annotations

import base64
import html
import json


def esc(value: object) -> str:
    """HTML-escaped text of any value (quotes too: safe in attributes)."""
    return html.escape("" if value is None else str(value), quote=True)

def data_uri(data: bytes, mime: str) -> str:
    """A ``data:`` URI of ``data``."""
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"

def img(data: bytes | None, mime: str, alt: str, cls: str = "") -> str:
    if data is None:
        return f'<p class="none">{esc(alt)}: no data</p>'
    c = f' class="{esc(cls)}"' if cls else ""
    return f'<img{c} src="{data_uri(data, mime)}" alt="{esc(alt)}">'

def script_json(obj: object) -> str:
    """JSON safe inside a ``<script>`` element (no ``</script>``, no ``<!--``)."""
    return (json.dumps(obj, separators=(",", ":"), allow_nan=False)
            .replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026"))
