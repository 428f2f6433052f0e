"""MkDocs hook: pages that live outside ``docs/``, added to the site where they are.

- ``notebooks/*.ipynb``: the worked examples, stored with their outputs. They are added as
  ``notebooks/NAME.ipynb`` before mkdocs-jupyter looks at the files (this hook runs at a higher
  priority than the plugin's ``on_files``), so the plugin renders them, without executing
  them (``execute: false`` in mkdocs.yml).
- ``benchmarks/results/*.md``: the tables the benchmark scripts write, added as
  ``benchmarks/results/NAME.md`` so that ``docs/benchmarks.md`` links to them as pages.

Nothing is copied: the pages are read from their own files, so the site cannot drift from
them.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

# Folders of the repository (relative to the folder of mkdocs.yml) and the files taken there.
OUTSIDE = (("notebooks", "*.ipynb"), ("benchmarks/results", "*.md"), ("benchmarks/results", "*.png"))


@event_priority(100)  # before mkdocs-jupyter's on_files (priority 0) wraps the notebooks
def on_files(files, config):
    root = Path(config.config_file_path).resolve().parent
    for folder, pattern in OUTSIDE:
        for path in sorted((root / folder).glob(pattern)):
            src_uri = path.relative_to(root).as_posix()
            if files.get_file_from_path(src_uri) is None:
                files.append(
                    File(src_uri, src_dir=str(root), dest_dir=config.site_dir,
                         use_directory_urls=config.use_directory_urls)
                )
    return files
