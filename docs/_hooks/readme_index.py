"""MkDocs hook: the site's home page is the README, its links into ``docs/`` made relative.

The README is the one overview of the library; serving it as ``index.md`` keeps the site's
home page and the repository's front page the same text.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files


def on_files(files: Files, config: MkDocsConfig) -> Files:
    readme = Path(config.config_file_path).parent / "README.md"
    text = readme.read_text(encoding="utf-8").replace("](docs/", "](")
    files.append(File.generated(config, "index.md", content=text))
    return files
