"""The campaign result store: one SQLite file in WAL mode in the campaign folder.

Every finished flight is one committed row, so killing the campaign at any instant loses
at most the flights in progress, and a rerun skips what is stored. Each configuration's
fingerprint (its scenario, controller, backend and the code version) is stored with it: a
rerun with a changed configuration under the same name is refused instead of mixing
results.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any, Iterable

KPI_NAMES = ("e_p", "e_a", "u_n", "u_e")


class StoreError(RuntimeError):
    pass


_MISSING = object()


def differences(old: Any, new: Any, path: str = "") -> list[str]:
    """What changed between two fingerprints, one ``dotted.key: old -> new`` per leaf that differs."""
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for k in sorted(set(old) | set(new)):
            sub = f"{path}.{k}" if path else str(k)
            a, b = old.get(k, _MISSING), new.get(k, _MISSING)
            if a is _MISSING:
                out.append(f"{sub} added")
            elif b is _MISSING:
                out.append(f"{sub} removed")
            else:
                out += differences(a, b, sub)
        return out
    return [] if old == new else [f"{path}: {old!r} -> {new!r}"]


class Store:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(self.path, timeout=30.0)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")
            self.db.executescript("""
                CREATE TABLE IF NOT EXISTS configs (name TEXT PRIMARY KEY, fingerprint TEXT NOT NULL);
                CREATE TABLE IF NOT EXISTS flights (
                    config TEXT NOT NULL, idx INTEGER NOT NULL, seed INTEGER NOT NULL,
                    e_p REAL, e_a REAL, u_n REAL, u_e REAL,
                    diverged INTEGER NOT NULL, diverged_at REAL, samples INTEGER NOT NULL,
                    wall REAL NOT NULL, PRIMARY KEY (config, idx));
            """)
            self.db.commit()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path} is not a usable campaign store ({exc}); "
                             "choose another --out folder") from None

    def close(self) -> None:
        self.db.close()

    def register(self, name: str, fingerprint: dict) -> None:
        """Record a configuration, or refuse it when the stored one differs."""
        fp = json.dumps(fingerprint, sort_keys=True)
        row = self.db.execute("SELECT fingerprint FROM configs WHERE name = ?", (name,)).fetchone()
        if row is None:
            with self.db:
                self.db.execute("INSERT INTO configs VALUES (?, ?)", (name, fp))
        elif row[0] != fp:
            changes = differences(json.loads(row[0]), json.loads(fp))
            raise StoreError(f"configuration {name!r} in {self.path} was run with different settings "
                             f"({'; '.join(changes)}); use a new --out folder for the new settings")

    def done(self, name: str) -> set[int]:
        return {r[0] for r in self.db.execute("SELECT idx FROM flights WHERE config = ?", (name,))}

    def add(self, name: str, idx: int, seed: int, kpis: dict, wall: float) -> None:
        with self.db:  # one transaction per flight
            self.db.execute(
                "INSERT OR IGNORE INTO flights VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (name, idx, seed, *(kpis.get(k) for k in KPI_NAMES), int(bool(kpis["diverged"])),
                 kpis.get("diverged_at"), int(kpis["samples"]), float(wall)))

    def rows(self, name: str, runs: int | None = None) -> list[dict]:
        q = "SELECT * FROM flights WHERE config = ?" + (" AND idx < ?" if runs is not None else "") + " ORDER BY idx"
        cur = self.db.execute(q, (name, runs) if runs is not None else (name,))
        cols = [c[0] for c in cur.description]
        return [dict(zip(cols, r)) for r in cur.fetchall()]

    def configs(self) -> Iterable[str]:
        return [r[0] for r in self.db.execute("SELECT name FROM configs ORDER BY name")]
