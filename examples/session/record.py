"""Re-record the example session: run the REPL on the virtual tabletop with the simulated arm,
the lines of session.txt piped in, then export that session next to this file and replay it.

    python examples/session/record.py [--weights FILE]

Run it whenever the default weights (or the detector) change: `cardbot replay --log
examples/session` compares today's decisions with the recorded ones, so the recording has to be
made with the model that is meant to pass. It uses a throw-away data directory, so your own
session log is not touched.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
CAMERA = "sim:5"  # the deal session.txt talks about


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", help="Lang-UNet weights (default: cardbot's default weights)")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from cardbot.session import DB_NAME, FRAMES_DIR, SessionLog

    with tempfile.TemporaryDirectory(prefix="cardbot-record-") as tmp:
        env = {k: v for k, v in os.environ.items() if not k.startswith("CARDBOT_")}
        env.update(CARDBOT_HOME=str(Path(tmp) / "home"), PYTHONPATH=str(ROOT))
        cmd = [sys.executable, "-m", "cardbot", "repl", "--camera", CAMERA, "--arm", "sim", "--yes"]
        if args.weights:
            cmd += ["--weights", args.weights]
        with open(HERE / "session.txt", "rb") as script:
            done = subprocess.run(cmd, stdin=script, env=env, cwd=ROOT)
        if done.returncode != 0:
            print(f"recording failed: `{' '.join(cmd)}` exited {done.returncode}", file=sys.stderr)
            return done.returncode
        staged = Path(tmp) / "export"
        with SessionLog.open(Path(tmp) / "home" / DB_NAME) as log:
            sessions = log.sessions()
            log.export_session(sessions[-1].id, staged)
        (HERE / DB_NAME).unlink(missing_ok=True)
        shutil.rmtree(HERE / FRAMES_DIR, ignore_errors=True)
        shutil.move(str(staged / DB_NAME), HERE / DB_NAME)
        shutil.move(str(staged / FRAMES_DIR), HERE / FRAMES_DIR)
        check = [sys.executable, "-m", "cardbot", "replay", "--log", str(HERE), "--no-log", "last"]
        if args.weights:
            check += ["--weights", args.weights]
        return subprocess.run(check, env=env, cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main())
