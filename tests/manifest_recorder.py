"""Stand-ins for MicroPython's manifest functions (tools/manifestfile.py is
not on PyPI): execute a manifest as the port's build does, from the
manifest's own folder, and record what would be frozen."""

import os
from pathlib import Path


class ManifestRecorder:
    def __init__(self):
        self.frozen = {}  # name in the image -> source path
        self.includes = []

    def include(self, path):
        self.includes.append(path)

    def package(self, name, files=None, base_path=".", opt=None):
        base = Path(os.getcwd()) / base_path / name
        assert files, "list the files: the emulator-only ones must stay out of the image"
        for f in files:
            self.frozen[name + "/" + f] = base / f

    def module(self, path, base_path=".", opt=None):
        self.frozen[path] = Path(os.getcwd()) / base_path / path

    def execute(self, manifest):
        """Run ``manifest`` with cwd at its folder (manifestfile's include())."""
        manifest = Path(manifest)
        old = os.getcwd()
        os.chdir(manifest.parent)
        try:
            exec(compile(manifest.read_text(), str(manifest), "exec"),
                 {"include": self.include, "package": self.package, "module": self.module})
        finally:
            os.chdir(old)
        return self
