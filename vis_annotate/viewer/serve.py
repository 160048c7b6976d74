"""Serve the viewer's static files on 127.0.0.1 (``vis-annotate view OUT --serve [PORT]``), and save
the edits made in it.

``POST /api/edits`` with an edit file as its JSON body (:mod:`vis_annotate.fix.edits`) writes it to
``OUT/edits/<UTC time>.json`` and answers ``201 {"saved": "edits/<name>.json"}``. Where it goes is
never taken from the request: the name is the server's clock (with ``-2``, ``-3``... when a file of
that second exists). The body must be an edit file of this version whose sequences are in the
dataset, at most 1 MB, sent as ``application/json`` to the loopback host the page was served from
(a page of another site cannot send that without a CORS preflight, which is not answered);
anything else is ``400`` (or ``403`` / ``404`` / ``413``) with ``{"error": "<one line>"}``.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import time
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

__all__ = ["HOST", "EDITS_ENDPOINT", "MAX_EDITS_BYTES", "make_server", "save_edits"]

log = logging.getLogger(__name__)

#: The only address served: the viewer is for the machine it runs on (use an SSH tunnel from afar).
HOST = "127.0.0.1"
EDITS_ENDPOINT = "/api/edits"
MAX_EDITS_BYTES = 1 << 20


def save_edits(body: bytes, edits_dir: Path, sequences: set[str] | None) -> Path:
    """Check an edit file's bytes and write them to ``edits_dir/<UTC time>.json`` (never overwriting).

    Args:
        body: the request body.
        edits_dir: ``OUT/edits``.
        sequences: the dataset's sequence names (None: not checked).

    Returns:
        The file written.

    Raises:
        EditError: the body is not a valid edit file, or names a sequence the dataset lacks.
    """
    from vis_annotate.fix.edits import EditError, parse_edits

    parsed = parse_edits(body, "the request")
    if sequences is not None:
        unknown = sorted(set(parsed.sequences()) - sequences)
        if unknown:
            raise EditError(f"the request: edits of sequence(s) not in the dataset: {', '.join(unknown)}")
    edits_dir.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    for n in range(1, 1000):
        path = edits_dir / (f"{stamp}.json" if n == 1 else f"{stamp}-{n}.json")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            continue
        with os.fdopen(fd, "wb") as f:
            f.write(body)
        return path
    raise EditError(f"{edits_dir}: a thousand edit files this second")


class _Handler(SimpleHTTPRequestHandler):
    """Static files of one folder, and the edits endpoint; requests logged at debug level."""

    def __init__(self, *args, edits_dir: Path, sequences: set[str] | None, **kw) -> None:
        self.edits_dir = edits_dir
        self.sequences = sequences
        super().__init__(*args, **kw)

    def end_headers(self) -> None:
        # A viewer written again must show its new files, not the browser's cached ones.
        self.send_header("Cache-Control", "no-cache")
        super().end_headers()

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - the base class's name
        log.debug("%s %s", self.address_string(), format % args)

    def _answer(self, status: int, payload: dict) -> None:
        body = json.dumps(payload).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def do_POST(self) -> None:  # noqa: N802 - the base class's naming
        from vis_annotate.fix.edits import EditError

        if self.path != EDITS_ENDPOINT:
            return self._answer(404, {"error": f"POST goes to {EDITS_ENDPOINT} only"})
        host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
        if host not in (HOST, "localhost"):
            return self._answer(403, {"error": f"requests to {HOST} only (got Host {host!r})"})
        if (self.headers.get("Content-Type") or "").split(";")[0].strip() != "application/json":
            return self._answer(400, {"error": "the body must be sent as application/json"})
        try:
            length = int(self.headers.get("Content-Length") or "")
        except ValueError:
            return self._answer(400, {"error": "a Content-Length is needed"})
        if not 0 < length <= MAX_EDITS_BYTES:
            return self._answer(413, {"error": f"an edit file of 1..{MAX_EDITS_BYTES} bytes, got {length}"})
        body = self.rfile.read(length)
        try:
            path = save_edits(body, self.edits_dir, self.sequences)
        except EditError as e:
            return self._answer(400, {"error": str(e)})
        except OSError as e:
            return self._answer(500, {"error": f"{self.edits_dir}: cannot write ({e.strerror or e})"})
        log.info("edits saved to %s", path)
        self._answer(201, {"saved": f"{path.parent.name}/{path.name}", "path": str(path)})


def _dataset_sequences(root: Path) -> set[str] | None:
    try:
        return set(json.loads((root / "manifest.json").read_text())["sequences"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def make_server(folder: str | Path, port: int = 8000, edits_dir: str | Path | None = None) -> ThreadingHTTPServer:
    """An HTTP server of ``folder``'s files on ``127.0.0.1:port`` (0: a free port), not yet serving:
    call ``serve_forever()`` (``server_port`` is the port it got).

    Args:
        folder: the viewer folder (``OUT/viewer``).
        port: the port.
        edits_dir: where saved edits go; default ``OUT/edits`` (beside the viewer folder).

    Raises:
        FileNotFoundError: ``folder`` has no ``index.html``.
        OSError: the port is taken or not allowed.
    """
    folder = Path(folder)
    if not (folder / "index.html").is_file():
        raise FileNotFoundError(f"{folder}: no index.html; write the viewer first (`vis-annotate view OUT`)")
    edits = Path(edits_dir) if edits_dir is not None else folder.resolve().parent / "edits"
    handler = functools.partial(
        _Handler, directory=str(folder), edits_dir=edits, sequences=_dataset_sequences(folder.resolve().parent)
    )
    return ThreadingHTTPServer((HOST, port), handler)
