"""``lightsout stage``: run one DVC stage's notebook with papermill, atomically and timed.

DVC calls, for every stage::

    lightsout stage notebooks/NN_name.ipynb --section NAME [--section OTHER] [-p key=value ...] \
        --out-notebook data/notebooks/NN_name[_site].ipynb --outs PATH [PATH ...] --timing data/timings/STAGE.json

- The values of the named ``params.yaml`` sections (read with ``yaml.safe_load``; library code
  never reads params.yaml) and the ``-p`` overrides become the notebook's papermill parameters.
  The notebook declares each one in its ``parameters`` cell; an unknown parameter is an error.
- Declared outputs are removed before the run and again if it fails, so a failed stage leaves no
  partial outputs and the next ``dvc repro`` reruns it from scratch.
- The stage's wall time goes to ``--timing`` (a DVC metric).
"""

from __future__ import annotations

import argparse
import ast
import json
import logging
import shutil
import time
from pathlib import Path

import yaml

logger = logging.getLogger(__name__)


def notebook_parameters(path: Path) -> set[str]:
    """Names assigned in a notebook's cell tagged ``parameters``."""
    nb = json.loads(Path(path).read_text())
    for cell in nb["cells"]:
        if "parameters" in cell.get("metadata", {}).get("tags", []):
            tree = ast.parse("".join(cell["source"]))
            names = set()
            for node in tree.body:
                if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                    names.add(node.target.id)
                elif isinstance(node, ast.Assign):
                    names.update(t.id for t in node.targets if isinstance(t, ast.Name))
            return names
    raise ValueError(f"{path}: no cell tagged 'parameters'")


def _parse_value(text: str):
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def resolve_parameters(
    notebook: Path,
    params_file: Path,
    sections: list[str],
    overrides: list[str],
    keys: list[str] | None = None,
) -> dict:
    """The notebook's parameters: sections merged, then top-level ``keys``, then ``-p`` overrides."""
    params = yaml.safe_load(params_file.read_text()) or {}
    values: dict = {}
    for s in sections:
        if s not in params:
            raise KeyError(f"{params_file}: no section '{s}' (sections: {', '.join(params)})")
        values.update(params[s])
    for k in keys or []:
        if k not in params:
            raise KeyError(f"{params_file}: no key '{k}'")
        values[k] = params[k]
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"-p expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        values[k] = _parse_value(v)
    declared = notebook_parameters(notebook)
    unknown = sorted(set(values) - declared)
    if unknown:
        raise KeyError(
            f"{notebook} does not declare parameters {unknown}; it declares {sorted(declared)}"
        )
    return values


def check_sites(params: dict, params_file: Path | str = "params.yaml") -> None:
    """Every site in ``sites`` comes from exactly one stage: ``twin.sites`` or ``ingest.sites``.

    ``dvc.yaml`` makes ``data/sites/<site>`` with the ``twin`` stage for each of ``twin.sites`` and
    the ``ingest`` stage for each of ``ingest.sites``; later stages run over ``sites``. A name
    in neither list would otherwise fail later as a missing folder, and one in both as DVC's
    "output specified in two stages".

    Raises:
        ValueError: naming the sites at fault and the key to change.
    """
    if "sites" not in params:
        return
    twin = list((params.get("twin") or {}).get("sites") or [])
    real = dict((params.get("ingest") or {}).get("sites") or {})
    both = sorted(set(twin) & set(real))
    if both:
        raise ValueError(
            f"{params_file}: {both} are in both twin.sites and ingest.sites; a site is generated "
            "or ingested, not both"
        )
    orphans = [s for s in params["sites"] if s not in twin and s not in real]
    if orphans:
        raise ValueError(
            f"{params_file}: sites {orphans} come from no stage: add each to twin.sites (a twin "
            "preset) or to ingest.sites (a real site's DJI folders)"
        )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("notebook", type=Path)
    p.add_argument(
        "--section", action="append", default=[], help="params.yaml section passed to the notebook"
    )
    p.add_argument(
        "--key",
        dest="keys",
        action="append",
        default=[],
        help="top-level params.yaml key passed under its own name",
    )
    p.add_argument(
        "-p",
        dest="overrides",
        action="append",
        default=[],
        help="extra parameter key=value (YAML value)",
    )
    p.add_argument("--params-file", type=Path, default=Path("params.yaml"))
    p.add_argument("--out-notebook", type=Path, required=True)
    p.add_argument(
        "--outs",
        nargs="*",
        type=Path,
        default=[],
        help="declared outputs: removed before and on failure",
    )
    p.add_argument("--timing", type=Path, help="write the wall time here (JSON)")


def run(args: argparse.Namespace) -> int:
    import papermill as pm

    check_sites(yaml.safe_load(args.params_file.read_text()) or {}, args.params_file)
    values = resolve_parameters(
        args.notebook, args.params_file, args.section, args.overrides, args.keys
    )
    logger.info("stage %s: parameters %s", args.notebook.name, json.dumps(values, default=str))
    for o in [*args.outs, args.out_notebook]:
        _remove(o)
    args.out_notebook.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        pm.execute_notebook(
            str(args.notebook),
            str(args.out_notebook),
            parameters=values,
            kernel_name="python3",
            progress_bar=False,
            log_output=False,
            cwd=str(Path.cwd()),
        )
    except BaseException:
        for o in args.outs:
            _remove(o)
        logger.error(
            "stage %s failed; its outputs were removed. The executed notebook %s shows the failing cell.",
            args.notebook.name,
            args.out_notebook,
        )
        raise
    wall = time.perf_counter() - t0
    if args.timing:
        args.timing.parent.mkdir(parents=True, exist_ok=True)
        args.timing.write_text(
            json.dumps({"stage": args.timing.stem, "wall_s": round(wall, 1)}) + "\n"
        )
    logger.info("stage %s: %.1f s", args.notebook.name, wall)
    return 0


def _remove(p: Path) -> None:
    if p.is_dir():
        shutil.rmtree(p)
    elif p.exists():
        p.unlink()
