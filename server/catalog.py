"""The scenario catalogue: the bundled scenario files plus uploaded ones (in memory, and as YAML in a
store directory when one is given, so they survive a restart).
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from nav_core.scenario import Scenario, ScenarioError, bundled_scenarios, dump_scenario, load_scenario

from .errors import ConflictError, NotFoundError

logger = logging.getLogger("nfatc.service")


class ScenarioCatalog:
    """Bundled scenario files plus uploaded ones (in memory, and as YAML in ``store_dir`` if given)."""

    def __init__(self, store_dir: str | Path | None = None):
        self._lock = threading.Lock()
        self._uploaded: dict[str, tuple[Scenario, str]] = {}
        self._parsed: dict[Path, tuple[float, Scenario]] = {}
        self.store_dir = Path(store_dir) if store_dir is not None else None
        if self.store_dir is not None:
            self.store_dir.mkdir(parents=True, exist_ok=True)
            for path in sorted(self.store_dir.glob("*.yaml")):
                try:
                    self._uploaded[path.stem] = (load_scenario(path), "stored")
                except ScenarioError as error:
                    logger.warning("skipping stored scenario %s: %s", path.name, error)

    def _bundled(self, path: Path) -> Scenario:
        mtime = path.stat().st_mtime
        cached = self._parsed.get(path)
        if cached is None or cached[0] != mtime:
            cached = (mtime, load_scenario(path))
            self._parsed[path] = cached
        return cached[1]

    def entries(self) -> list[dict[str, str]]:
        out = []
        with self._lock:
            for name, path in bundled_scenarios().items():
                try:
                    out.append({"name": name, "description": self._bundled(path).description, "source": "bundled"})
                except (ScenarioError, OSError) as error:
                    logger.debug("bundled scenario %s does not load: %s", name, error)
            for name, (scenario, source) in sorted(self._uploaded.items()):
                out.append({"name": name, "description": scenario.description, "source": source})
        return out

    def names(self) -> list[str]:
        return [entry["name"] for entry in self.entries()]

    def get(self, name: str) -> Scenario:
        with self._lock:
            if name in self._uploaded:
                return self._uploaded[name][0]
            path = bundled_scenarios().get(name)
            if path is not None:
                return self._bundled(path)
        raise NotFoundError("scenario", f"no scenario named {name!r}")

    def add(self, scenario: Scenario) -> dict[str, str]:
        with self._lock:
            if scenario.name in self._uploaded or scenario.name in bundled_scenarios():
                raise ConflictError("name", f"a scenario named {scenario.name!r} already exists")
            source = "uploaded"
            if self.store_dir is not None:
                dump_scenario(scenario, self.store_dir / f"{scenario.name}.yaml")
                source = "stored"
            self._uploaded[scenario.name] = (scenario, source)
        return {"name": scenario.name, "description": scenario.description, "source": source}
