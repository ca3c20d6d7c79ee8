"""One file of a project, found and downloaded through the package indexes pip is configured with.

``pip_settings()`` reads pip's own settings: each key from its environment variable (``PIP_INDEX_URL``,
``PIP_EXTRA_INDEX_URL``, ``PIP_CERT``, ``PIP_DEFAULT_TIMEOUT``, ``PIP_NO_INDEX``), else from what
``python -m pip config list`` reports (its ``download.`` then ``global.`` entries), else, where pip cannot be
run, from pip's configuration files read in pip's order. ``indexes()`` is the order pip asks them in: the
index URL (PyPI's ``https://pypi.org/simple`` by default), then each extra index.

``find(project, filename)`` asks each index's simple API for the project's page, as pip does: PEP 691 JSON
(``Accept: application/vnd.pypi.simple.v1+json``), or the PEP 503 HTML page where the index serves only that
(its links carry ``#sha256=``); ``file://`` indexes are read from disk (a folder's ``index.html``), a relative
file URL is resolved against the page's URL, and credentials in an index URL are sent to its host only.
``download(url, dest, sha256)`` streams the file beside ``dest`` under a temporary name, with a progress bar,
and publishes it only when its SHA-256 is the one pinned. Nothing here installs or runs anything.
"""
from __future__ import annotations

import ast
import base64
import configparser
import hashlib
import json
import os
import re
import ssl
import subprocess
import sys
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from settling.errors import DataError
from settling.io import replaced

DEFAULT_INDEX = "https://pypi.org/simple"
JSON_TYPE = "application/vnd.pypi.simple.v1+json"
ACCEPT = f"{JSON_TYPE}, application/vnd.pypi.simple.v1+html;q=0.2, text/html;q=0.01"
KEYS = ("index-url", "extra-index-url", "cert", "timeout", "no-index")


@dataclass
class Settings:
    """What of pip's configuration a download reads."""

    index_url: str = DEFAULT_INDEX
    extra_index_urls: List[str] = field(default_factory=list)
    cert: Optional[str] = None
    timeout: float = 60.0
    no_index: bool = False

    def indexes(self) -> List[str]:
        """The indexes in the order pip asks them: the index URL, then each extra index."""
        return [] if self.no_index else [self.index_url, *[u for u in self.extra_index_urls if u != self.index_url]]


def _pip_config_list() -> Optional[Dict[str, str]]:
    """{'section.key': value} from ``python -m pip config list``, or None where pip cannot be run."""
    try:
        out = subprocess.run([sys.executable, "-m", "pip", "config", "list"], capture_output=True, text=True,
                             timeout=60, env={**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1"})
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    found = {}
    for line in out.stdout.splitlines():
        key, sep, value = line.partition("=")
        if not sep:
            continue
        try:
            found[key.strip()] = str(ast.literal_eval(value.strip()))
        except (ValueError, SyntaxError):
            found[key.strip()] = value.strip().strip("'\"")
    return found


def _config_files() -> List[Path]:
    """pip's configuration files, in the order it reads them (a later one wins): site-wide, user, the
    environment's, then ``PIP_CONFIG_FILE``."""
    env_file = os.environ.get("PIP_CONFIG_FILE")
    if env_file == os.devnull:
        return []
    xdg_dirs = os.environ.get("XDG_CONFIG_DIRS") or "/etc/xdg"
    files = [Path(d) / "pip" / "pip.conf" for d in xdg_dirs.split(os.pathsep) if d] + [Path("/etc/pip.conf")]
    config_home = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    files += [Path.home() / ".pip" / "pip.conf", config_home / "pip" / "pip.conf", Path(sys.prefix) / "pip.conf"]
    if env_file:
        files.append(Path(env_file))
    return files


def _config_files_read() -> Dict[str, str]:
    """{'section.key': value} from pip's configuration files (where ``pip config list`` cannot be run)."""
    found = {}
    for path in _config_files():
        parser = configparser.RawConfigParser()
        try:
            parser.read(path)
        except (OSError, configparser.Error):
            continue
        for section in parser.sections():
            for key, value in parser.items(section):
                found[f"{section}.{key}"] = value
    return found


def pip_settings() -> Settings:
    """pip's settings for a download: its environment variables first, then its configuration."""
    config = None
    values = {}
    for key in KEYS:
        env = os.environ.get("PIP_" + key.upper().replace("-", "_"))
        if key == "timeout" and env is None:
            env = os.environ.get("PIP_DEFAULT_TIMEOUT")
        if env is not None:
            values[key] = env
            continue
        if config is None:
            config = _pip_config_list()
            if config is None:
                config = _config_files_read()
        for section in ("download", "global"):
            if f"{section}.{key}" in config:
                values[key] = config[f"{section}.{key}"]
                break
        if key == "timeout" and key not in values and "global.default-timeout" in config:
            values[key] = config["global.default-timeout"]
    s = Settings()
    if values.get("index-url", "").strip():
        s.index_url = values["index-url"].split()[0]
    s.extra_index_urls = values.get("extra-index-url", "").split()
    s.cert = values.get("cert") or None
    try:
        s.timeout = float(values.get("timeout", s.timeout))
    except ValueError:
        pass
    s.no_index = values.get("no-index", "").strip().lower() in ("1", "true", "yes", "on")
    return s


def normalize(project: str) -> str:
    """The project's name as the simple API spells it (PEP 503)."""
    return re.sub(r"[-_.]+", "-", project).lower()


def _strip_credentials(url: str) -> Tuple[str, Optional[str], Optional[str]]:
    """(url without user:password, its host, the Basic authorization header value or None)."""
    parts = urllib.parse.urlsplit(url)
    if parts.username is None:
        return url, parts.hostname, None
    netloc = parts.hostname + (f":{parts.port}" if parts.port else "")
    token = f"{urllib.parse.unquote(parts.username)}:{urllib.parse.unquote(parts.password or '')}"
    auth = "Basic " + base64.b64encode(token.encode()).decode()
    return urllib.parse.urlunsplit(parts._replace(netloc=netloc)), parts.hostname, auth


class Client:
    """Reads URLs with pip's certificate bundle and timeout, and an index's credentials for its host only."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.auth: Dict[str, str] = {}
        self.context = ssl.create_default_context(cafile=settings.cert) if settings.cert else None

    def index(self, url: str) -> str:
        """``url`` with its credentials, if any, remembered for its host and taken out."""
        url, host, auth = _strip_credentials(url)
        if auth and host:
            self.auth[host] = auth
        return url

    def open(self, url: str, accept: Optional[str] = None):
        """(a readable response, its content type, its size or None); a ``file://`` folder is its index.html."""
        if url.startswith("file:"):
            path = Path(urllib.request.url2pathname(urllib.parse.urlsplit(url).path))
            if path.is_dir():
                path = path / "index.html"
            kind = JSON_TYPE if path.suffix == ".json" else "text/html"
            return open(path, "rb"), kind, path.stat().st_size
        request = urllib.request.Request(url, headers={"User-Agent": "settling (pip-compatible fetch)"})
        if accept:
            request.add_header("Accept", accept)
        host = urllib.parse.urlsplit(url).hostname
        if host in self.auth:
            request.add_header("Authorization", self.auth[host])
        response = urllib.request.urlopen(request, timeout=self.settings.timeout, context=self.context)
        size = response.headers.get("Content-Length")
        return response, response.headers.get_content_type(), int(size) if size and size.isdigit() else None


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links, self.base = [], None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "base" and attrs.get("href") and self.base is None:
            self.base = attrs["href"]
        elif tag == "a" and attrs.get("href"):
            self.links.append(attrs["href"])


def _files(body: bytes, kind: str, page: str) -> List[Tuple[str, str, Optional[str]]]:
    """[(filename, absolute url, sha256 or None)] of a project page, JSON (PEP 691) or HTML (PEP 503)."""
    out = []
    if kind == JSON_TYPE:
        for f in json.loads(body.decode("utf-8")).get("files", []):
            url = urllib.parse.urljoin(page, f["url"])
            out.append((f.get("filename") or _name(url), url, (f.get("hashes") or {}).get("sha256")))
        return out
    links = _Links()
    links.feed(body.decode("utf-8", errors="replace"))
    base = urllib.parse.urljoin(page, links.base) if links.base else page
    for href in links.links:
        url, _, fragment = urllib.parse.urljoin(base, href).partition("#")
        sha = fragment[len("sha256="):] if fragment.startswith("sha256=") else None
        out.append((_name(url), url, sha))
    return out


def _name(url: str) -> str:
    return urllib.parse.unquote(urllib.parse.urlsplit(url).path.rstrip("/").rsplit("/", 1)[-1])


def find(project: str, filename: str, settings: Optional[Settings] = None):
    """(client, url, the sha256 its index publishes or None, the index) of ``filename`` on the first index that
    carries it, or (client, None, None, what each index said) when none does."""
    settings = pip_settings() if settings is None else settings
    client = Client(settings)
    said = []
    for index in settings.indexes():
        base = client.index(index)
        page = base.rstrip("/") + f"/{normalize(project)}/"
        shown = _strip_credentials(index)[0]
        try:
            response, kind, _ = client.open(page, accept=ACCEPT)
            with response:
                body = response.read()
            files = _files(body, kind, page)
        except urllib.error.HTTPError as err:
            said.append(f"{shown}: {'no ' + project if err.code == 404 else f'HTTP {err.code}'}")
            continue
        except FileNotFoundError:
            said.append(f"{shown}: no {project}")
            continue
        except (OSError, ValueError, KeyError, TypeError) as err:    # no network, a bad page
            reason = getattr(err, "reason", None) or err
            said.append(f"{shown}: {' '.join(str(reason).split())[:80]}")
            continue
        for name, url, sha in files:
            if name == filename:
                return client, url, sha, shown
        said.append(f"{shown}: no {filename}")
    return client, None, None, "; ".join(said) or "pip is configured with no index (no-index)"


def download(client: Client, url: str, dest: Path, sha256: str, *, desc: str) -> Path:
    """``url`` at ``dest`` (written under a temporary name beside it, renamed once its SHA-256 is ``sha256``); a
    progress bar while it comes. A mismatch is a DataError, and nothing is left behind."""
    from settling.progress import progress
    dest, h = Path(dest), hashlib.sha256()
    with replaced(dest, ".part") as tmp:
        response, _, size = client.open(url)
        with response, open(tmp, "wb") as out, progress(total=size, desc=desc, unit="B", unit_scale=True,
                                                        unit_divisor=1024) as bar:
            while True:
                chunk = response.read(1 << 20)
                if not chunk:
                    break
                h.update(chunk)
                out.write(chunk)
                bar.update(len(chunk))
        if h.hexdigest() != sha256:
            raise DataError(f"{url} has sha256 {h.hexdigest()}, not the pinned {sha256}; refusing it")
    return dest
