"""The recording as a person sees it: the real Rerun viewer, headless, a PNG of chosen tabs.

    python docs/screenshots.py RUN/run.rrd docs/ [--road s_curve_10] [--time 9]

Writes ``docs/recording_road.png`` (the road's tab, time cursor at ``--time`` s) and
``docs/recording_training.png`` (the training tab). Needs software Vulkan once per machine:
``apt-get install -y mesa-vulkan-drivers libvulkan1``. Tabs are found by name at any depth
of the blueprint (road tabs sit in groups: training roads, held-out roads).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

from rerun.experimental import ViewerClient


def _containers(bp: dict) -> dict:
    return {k: v["ContainerBlueprint"] for k, v in bp.items() if "ContainerBlueprint" in v}


def _name(bp: dict, key: str) -> str:
    v = bp.get(key, {})
    return (v.get("ContainerBlueprint") or v.get("ViewBlueprint") or {}).get("display_name", key)


def activate(client: ViewerClient, tab: str) -> None:
    """Make the tab named ``tab`` active, and every Tabs container on the way to it."""
    bp = client.get_blueprint().blueprint
    parents = {child: key for key, c in _containers(bp).items() for child in c.get("contents", [])}
    target = next((k for k in bp if _name(bp, k) == tab), None)
    if target is None:
        raise SystemExit(f"no tab named {tab!r} in the blueprint")
    node = target
    while node in parents:
        parent = parents[node]
        if bp[parent]["ContainerBlueprint"].get("container_kind") == "Tabs":
            bp[parent]["ContainerBlueprint"]["active_tab"] = node
        node = parent
    client.set_blueprint(bp, of="recording")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd")
    ap.add_argument("out")
    ap.add_argument("--road", default="s_curve_10")
    ap.add_argument("--time", type=float, default=9.0)
    ap.add_argument("--port", type=int, default=19878)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp/xdg-rerun")
    Path(os.environ["XDG_RUNTIME_DIR"]).mkdir(exist_ok=True)
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    client = ViewerClient.spawn(headless=True, port=args.port, executable_path=exe, memory_limit="4GB")
    try:
        time.sleep(3)
        client.open(str(Path(args.rrd).resolve()))
        start = time.time()
        while client.get_state().loading and time.time() - start < 120:
            time.sleep(1)
        shots = ((args.road, "recording_road.png", args.time), ("training", "recording_training.png", None))
        for tab, name, at in shots:
            activate(client, tab)
            if at is not None:
                client.set_time("time", duration=at, play_state="paused")
            time.sleep(4)
            client.save_screenshot(str(out / name))
            print(f"wrote {out / name}")
    finally:
        client.quit()


if __name__ == "__main__":
    main(sys.argv[1:])
