"""MkDocs hook: the API reference and the command line reference, generated at build time.

**API pages.** Every package of ``[tool.setuptools] packages`` in ``pyproject.toml`` gets the page
``api/<name>.md`` (``<name>`` is the last part of the import name, ``core`` for ``stability_nav``), listed in the
nav's "API reference" section in the order of ``packages``. The page's ``::: module`` lines are generated: the
package itself, then every module found on disk in its folder (the folder from
``[tool.setuptools.package-dir]``), so a new module is documented without anyone listing it. A hand-written
``docs/api/<name>.md`` is the page's title and introduction; without one the page is just the title. The build
fails on a hand-written ``:::`` line in an API page, on an API page of no package, and on a sub-folder with an
``__init__.py`` that ``packages`` does not list (it would not be installed).

**Command line page.** ``docs/cli.md`` is hand-written prose with the marker :data:`CLI_MARKER`; the hook puts
there one section per command and command group of the typer app :data:`CLI_APP`, walked recursively in
registration order, each the command's ``--help`` text as ``stability-nav ... --help`` prints it (80 columns).
The build fails when the prose above the marker does not name every command in backquotes (its summary table).
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import tomllib
from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[2]
API_DIR = "api"
NAV_SECTION = "API reference"
CLI_PAGE = "cli.md"
CLI_MARKER = "<!-- command reference -->"
CLI_APP = "stability_nav.app.cli:app"
PROG = "stability-nav"
HELP_WIDTH = 80


def _setuptools(root: Path = ROOT) -> dict:
    return tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]


def package_folder(name: str, mapping: dict[str, str], root: Path = ROOT) -> Path:
    """The source folder of package ``name``: its longest mapped prefix's folder, then the rest of the name."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in mapping:
            return root.joinpath(mapping[prefix], *parts[n:])
    return root.joinpath(*parts)


def api_pages(root: Path = ROOT) -> dict[str, tuple[str, list[str]]]:
    """``api/<name>.md`` -> (package, its modules: the package first, then its modules on disk, sorted)."""
    cfg = _setuptools(root)
    packages, mapping = list(cfg["packages"]), cfg.get("package-dir", {})
    pages: dict[str, tuple[str, list[str]]] = {}
    for package in packages:
        folder = package_folder(package, mapping, root)
        if not (folder / "__init__.py").is_file():
            raise PluginError(f"package {package}: {folder} has no __init__.py")
        for sub in sorted(p for p in folder.iterdir() if (p / "__init__.py").is_file()):
            if f"{package}.{sub.name}" not in packages:
                raise PluginError(f"{sub} is a package that [tool.setuptools] packages does not list")
        modules = [package, *(f"{package}.{p.stem}" for p in sorted(folder.glob("*.py")) if p.name != "__init__.py")]
        uri = f"{API_DIR}/{'core' if package == 'stability_nav' else package.rsplit('.', 1)[-1]}.md"
        if uri in pages:
            raise PluginError(f"{package} and {pages[uri][0]} would share the API page {uri}")
        pages[uri] = (package, modules)
    return pages


def on_config(config):
    """Fill the nav's API section with one page per package."""
    entries = list(api_pages())
    nav = config["nav"] or []
    for item in nav:
        if isinstance(item, dict) and NAV_SECTION in item:
            item[NAV_SECTION] = entries
            break
    else:
        nav.append({NAV_SECTION: entries})
    config["nav"] = nav
    return config


def on_files(files, config):
    """Add the API pages that have no hand-written introduction; refuse pages of no package."""
    pages = api_pages()
    for file in files.documentation_pages():
        if file.src_uri.startswith(f"{API_DIR}/") and file.src_uri not in pages:
            raise PluginError(f"docs/{file.src_uri} is the API page of no package in [tool.setuptools] packages")
    for uri, (package, _) in pages.items():
        if files.get_file_from_path(uri) is None:
            files.append(File.generated(config, uri, content=f"# `{package}`\n"))
    return files


def on_page_markdown(markdown, page, config, files):
    """Append the generated ``:::`` lines to an API page; put the command reference into the CLI page."""
    uri = page.file.src_uri
    pages = api_pages()
    if uri in pages:
        if re.search(r"^:::", markdown, flags=re.MULTILINE):
            raise PluginError(f"docs/{uri}: the ::: lines of an API page are generated; remove the hand-written ones")
        return markdown.rstrip() + "\n\n" + "\n\n".join(f"::: {m}" for m in pages[uri][1]) + "\n"
    if uri == CLI_PAGE:
        return cli_markdown(markdown)
    return markdown


def _load_app():
    module, _, attr = CLI_APP.partition(":")
    return getattr(importlib.import_module(module), attr)


def commands(app=None) -> list[tuple[list[str], object]]:
    """(path, click command) of the app and every command and group under it, depth first, as registered."""
    import typer.main

    def walk(cmd, path):
        out = [(path, cmd)]
        for name, sub in getattr(cmd, "commands", {}).items():
            if not getattr(sub, "hidden", False):
                out += walk(sub, [*path, name])
        return out

    return walk(typer.main.get_command(app if app is not None else _load_app()), [])


def help_text(app, path: list[str]) -> str:
    """``stability-nav PATH --help`` as the command line prints it."""
    from typer.testing import CliRunner

    res = CliRunner().invoke(app, [*path, "--help"], prog_name=PROG, terminal_width=HELP_WIDTH)
    if res.exit_code != 0:
        raise PluginError(f"`{PROG} {' '.join(path)} --help` exited {res.exit_code}: {res.output}")
    return res.output.rstrip()


def cli_markdown(markdown: str) -> str:
    """``markdown`` with :data:`CLI_MARKER` replaced by the generated command reference."""
    if markdown.count(CLI_MARKER) != 1:
        raise PluginError(f"docs/{CLI_PAGE} needs the marker {CLI_MARKER!r} exactly once")
    prose = markdown.split(CLI_MARKER)[0]
    app = _load_app()
    found = commands(app)
    leaves = [" ".join(path) for path, cmd in found if path and not hasattr(cmd, "commands")]
    unnamed = [name for name in leaves if f"`{name}`" not in prose]
    if unnamed:
        raise PluginError(f"docs/{CLI_PAGE} does not name the commands {unnamed} (add them to its table)")
    sections = [
        f"## {' '.join([PROG, *path])}\n\n```text\n{help_text(app, path)}\n```" for path, _ in found
    ]
    return markdown.replace(CLI_MARKER, "\n\n".join(sections))
