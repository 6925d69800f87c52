"""The REPL: a prompt where each line is an instruction for the assistant, or a `:command`.

    repl = Repl(bot, LineReader(history_path), show=..., log=..., ask=..., yes=False)
    code = repl.run()                      # until :quit, Ctrl-D or the end of a piped script

On a terminal the line is read through the stdlib readline module (editing, and a history
file in the data directory kept across runs); from a pipe (`cardbot repl < script.txt`) lines
are read plainly, with no prompt, blank lines and `# comments` skipped. Ctrl-C during a move
stops the arm (execute_plan's stop path: force-stop, queue cleared, pump off) and comes back
to the prompt; Ctrl-C at the prompt clears the line; Ctrl-D or :quit leaves (exit 0). A piped
script ends with exit 0 too, unless an arm command failed on the way (4) or an interaction
could not be logged (6), so a script run by a machine can tell.

Logged (one row each, in the REPL's session): every instruction, and every :undo with its
plan and result; :look, :dry, :home and :stop decide nothing and are not logged.

The loop knows nothing of the CLI: showing a result, logging it and asking yes/no are passed
in by cardbot.cli.repl_cmd, so this module does no rendering of its own beyond short lines.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .errors import CardbotError

HISTORY_NAME = "repl_history"
HISTORY_LENGTH = 1000
PROMPT = "cardbot> "

COMMANDS = {
    ":look": "detect the cards on the table and show them",
    ":undo": "put the last moved card back where it was picked up",
    ":dry": "toggle dry run (plans are shown, nothing moves)",
    ":home": "send the arm to its home position",
    ":stop": "stop the arm at once and turn the pump off",
    ":help": "show this help",
    ":quit": "leave (Ctrl-D does the same)",
}

EXIT_ARM_FAILED = 4
EXIT_NOT_LOGGED = 6


@dataclass(frozen=True)
class Move:
    """A card the arm moved in this session, enough to put it back."""

    card: str
    from_mm: tuple[float, float]  # table frame: where its centre was before the move
    from_angle_deg: float  # table frame
    to_mm: tuple[float, float]  # table frame: where it was seen after the move (or was meant to go)


class LineReader:
    """Lines from a terminal (readline, history file) or from a pipe (no prompt, no history)."""

    def __init__(self, history_path: Optional[Path], *, interactive: Optional[bool] = None, prompt: str = PROMPT,
                 stream=None):
        self.stream = sys.stdin if stream is None else stream
        self.interactive = self.stream.isatty() if interactive is None else interactive
        self.history_path = history_path
        self.prompt = prompt
        self._readline = None

    def start(self) -> Optional[str]:
        """Load the history; a warning when it cannot be read (the REPL still works)."""
        if not self.interactive:
            return None
        try:
            import readline  # line editing for input() from here on
        except ImportError:  # a Python built without it (Windows): plain lines, no history
            return "line editing and history are off: this Python has no readline module"
        self._readline = readline
        readline.set_history_length(HISTORY_LENGTH)
        if self.history_path is not None and self.history_path.is_file():
            try:
                readline.read_history_file(str(self.history_path))
            except OSError as e:
                return f"the REPL history {self.history_path} cannot be read ({e.strerror}); starting without it"
        return None

    def read(self) -> str:
        """The next line; EOFError at the end (Ctrl-D), KeyboardInterrupt on Ctrl-C."""
        if self.interactive:
            return input(self.prompt)
        line = self.stream.readline()
        if not line:
            raise EOFError
        return line.rstrip("\r\n")

    def forget_last(self) -> None:
        """Drop the newest history entry (a yes/no answer is not worth recalling)."""
        if self._readline is not None:
            n = self._readline.get_current_history_length()
            if n > 0:
                self._readline.remove_history_item(n - 1)

    def save(self) -> Optional[str]:
        """Write the history file; a warning when it cannot be written."""
        if self._readline is None or self.history_path is None:
            return None
        try:
            self.history_path.parent.mkdir(parents=True, exist_ok=True)
            self._readline.write_history_file(str(self.history_path))
        except OSError as e:
            return f"the REPL history could not be saved to {self.history_path} ({e.strerror})"
        return None


class Repl:
    """The loop and its commands over an opened Assistant."""

    def __init__(self, bot, reader: LineReader, *, show: Callable, log: Callable, ask: Callable[[str], bool],
                 out, err, yes: bool = False):
        self.bot = bot
        self.reader = reader
        self.show = show  # show(SayResult): print it
        self.log = log  # log(SayResult) -> warning or None
        self.ask = ask  # ask(question) -> bool, on a terminal
        self.out, self.err = out, err
        self.yes = yes
        self.arm_mode = bot.config.arm  # the arm it was started with; :dry switches to dry-run and back
        self.dry = self.arm_mode == "dry-run"
        self.moves: list[Move] = []  # cards moved, newest last (:undo pops)
        self.failures: set[int] = set()  # exit codes earned on the way (piped scripts report them)

    # ---- the loop ----
    def run(self) -> int:
        warning = self.reader.start()
        if warning:
            self.err.print(f"[yellow]warning:[/] {warning}")
        if self.reader.interactive:
            self.err.print("type an instruction, or :help; Ctrl-D leaves", markup=False)
        try:
            while True:
                try:
                    line = self.reader.read().strip()
                except KeyboardInterrupt:  # Ctrl-C at the prompt: drop the line, ask again
                    self.err.print("")
                    continue
                except EOFError:
                    if self.reader.interactive:
                        self.err.print("")
                    break
                if not line or line.startswith("#"):
                    continue
                if not self.reader.interactive:
                    self.err.print(f"> {line}", markup=False, highlight=False)
                try:
                    if not self.handle(line):
                        break
                except KeyboardInterrupt:  # outside a move (model, camera, homing): stop anyway
                    self.err.print(f"[yellow]interrupted:[/] {self._stop_quietly()}; back at the prompt")
        finally:
            warning = self.reader.save()
            if warning:
                self.err.print(f"[yellow]warning:[/] {warning}")
        if self.reader.interactive:
            return 0
        return max(self.failures, default=0)

    def handle(self, line: str) -> bool:
        """Do one line; False when the REPL should end."""
        if line.startswith(":"):
            word = line.split()[0].lower()
            if word in (":quit", ":q", ":exit"):
                return False
            action = {":look": self.look, ":undo": self.undo, ":dry": self.toggle_dry, ":home": self.home,
                      ":stop": self.stop, ":help": self.help}.get(word)
            if action is None:
                self.err.print(f"[bold red]error:[/] unknown command {word}; :help lists the commands",
                               highlight=False)
                return True
            self._guarded(action)
            return True
        self._guarded(lambda: self.instruction(line))
        return True

    def _guarded(self, action: Callable[[], None]) -> None:
        """Run a command; an expected error is one red line and the prompt comes back."""
        from .execute import ExecutionInterrupted

        try:
            action()
        except ExecutionInterrupted as e:  # Ctrl-C during a move: execute_plan already stopped the arm
            self.err.print(f"[yellow]stopped:[/] {e}")
        except CardbotError as e:
            self.err.print(f"[bold red]error:[/] {e}", highlight=False)
            if _is_arm_error(e):
                self.failures.add(EXIT_ARM_FAILED)

    # ---- instructions ----
    def instruction(self, text: str) -> None:
        from .execute import ExecutionInterrupted

        try:
            result = self.bot.say(text, confirm=self._confirm)
        except ExecutionInterrupted as e:
            self._record(self._interrupted(text, str(e)))
            raise
        self.show(result)
        self._record(result)
        r = result.result
        if r.get("ok") is False and not str(r.get("error", "")).startswith("cancelled"):
            self.failures.add(EXIT_ARM_FAILED)
        if result.plan is not None and r.get("moved") and r.get("ok"):
            v = result.verification
            to_mm = v.center_mm if v is not None and v.center_mm is not None else result.plan.place_mm
            self.moves.append(Move(result.plan.card, tuple(result.plan.pick_mm), result.plan.pick_angle_deg,
                                   tuple(to_mm)))

    def _confirm(self, plan) -> bool:
        from .planner import card_name

        name = card_name(plan.card)
        if not self.yes:
            if not self.reader.interactive:
                self.err.print("not moving: no terminal to ask for confirmation; start the REPL with --yes to move "
                               "without asking", markup=False)
                return False
            answer = self.ask(f"Move the {name} now?")
            self.reader.forget_last()
            if not answer:
                return False
        self.err.print(f"moving the {name} (Ctrl-C stops the arm)", markup=False)
        return True

    def _record(self, result) -> None:
        warning = self.log(result)
        if warning:
            self.err.print(f"[yellow]warning:[/] {warning}")
            self.failures.add(EXIT_NOT_LOGGED)

    def _interrupted(self, text: str, message: str):
        """A SayResult for an instruction whose move Ctrl-C stopped (so the log keeps it)."""
        from .assistant import SayResult

        return SayResult(instruction=text, reading=None, detections=(), pick=None, place=None, refusal=None,
                         plan=None, rows=(), result={"mode": self.bot.config.arm, "moved": True, "ok": False,
                                                     "error": message, "error_type": "ExecutionInterrupted"},
                         verification=None, warnings=(), notes=tuple(self.bot.notes), timings_ms={})

    # ---- commands ----
    def help(self) -> None:
        self.out.print("Type an instruction, e.g. \"move the 7 one space left of the 3\", or a command:", markup=False)
        for name, text in COMMANDS.items():
            self.out.print(f"  {name:<7} {text}", markup=False)
        self.out.print("Ctrl-C stops a move (or clears the line); Ctrl-D leaves. "
                       f"Now: {'dry run, nothing moves' if self.dry else f'the {self.arm_mode} arm moves'}.",
                       markup=False)

    def look(self) -> None:
        from .ui import cards_table

        frame = self.bot.capture()
        dets = self.bot.detect(frame)
        if not dets:
            self.out.print("I don't see any cards on the table", markup=False)
            return
        self.out.print(cards_table(dets))

    def toggle_dry(self) -> None:
        if self.arm_mode == "dry-run":
            self.out.print("dry run stays on: this REPL has no arm (start it with --arm sim or --arm dobot)",
                           markup=False)
            return
        self.dry = not self.dry
        self.bot.config = dataclasses.replace(self.bot.config, arm="dry-run" if self.dry else self.arm_mode,
                                              arm_from_default=False)
        self.out.print("dry run on: plans are shown, nothing moves" if self.dry
                       else f"dry run off: the {self.arm_mode} arm moves", markup=False)

    def _arm_for(self, what: str):
        if self.bot.arm is None:
            self.out.print(f"no arm to {what}: this REPL runs dry (start it with --arm sim or --arm dobot)",
                           markup=False)
            return None
        self.bot.connect_arm()
        return self.bot.arm

    def home(self) -> None:
        if self.dry and self.bot.arm is not None:
            self.out.print("dry run is on, so the arm stays where it is (:dry to turn it off)", markup=False)
            return
        arm = self._arm_for("home")
        if arm is not None:
            self.err.print("homing (Ctrl-C stops the arm)", markup=False)
            self.out.print(f"home: {arm.home()}", markup=False)

    def stop(self) -> None:
        if self.bot.arm is None or not self.bot.arm.connected:
            self.out.print("no arm is connected, nothing to stop", markup=False)
            return
        self.bot.arm.stop()
        self.out.print("stopped: the arm's queue was cleared and the pump turned off", markup=False)

    def _stop_quietly(self) -> str:
        """After Ctrl-C outside execute_plan: stop the arm if there is one; what happened."""
        arm = self.bot.arm
        if arm is None or not arm.connected:
            return "nothing was moving"
        try:
            arm.stop()
        except CardbotError as e:
            return f"stopping the arm failed ({e}); switch the arm off"
        return "the arm was stopped and the pump turned off"

    def undo(self) -> None:
        """Plan the last moved card back to where it was picked, through the same checks."""
        from .assistant import Pick, Place, SayResult
        from .geometry import table_to_board
        from .planner import Refusal, card_name, plan_pick_place, plan_to_rows, table_card

        if not self.moves:
            self.out.print("nothing to undo: no card has been moved in this session", markup=False)
            return
        move = self.moves[-1]
        bot, cal = self.bot, self.bot.calibration
        if not self.dry:
            bot.connect_arm()
        frame = bot.capture()
        dets = bot.detect(frame)
        mode = bot.config.arm
        base = dict(instruction=":undo", reading=None, detections=dets, rows=(), verification=None,
                    warnings=(), notes=tuple(bot.notes), timings_ms={}, frame=frame)
        same = [i for i, d in enumerate(dets) if d.card == move.card]
        if not same:
            result = SayResult(pick=None, place=None, plan=None, result={"mode": mode, "moved": False},
                               refusal=f"I don't see the {card_name(move.card)} any more, so I cannot put it back",
                               refusal_kind="card_not_seen", **base)
            self._show_undo(result)
            self._record(result)
            return
        cards = [table_card(d, cal) for d in dets]
        index = min(same, key=lambda i: math.dist(cards[i].center_mm, move.to_mm))
        det = dets[index]
        target_px = cal.table_to_px(np.array([move.from_mm]))[0]  # (2,)
        target_board = table_to_board(np.array([move.from_mm]), cal.pitch_mm)[0]  # (2,)
        pick = Pick(det.card, tuple(det.center_px), tuple(cards[index].center_mm), 1.0, index)
        place = Place((float(target_board[0]), float(target_board[1])), move.from_mm,
                      (float(target_px[0]), float(target_px[1])), 1.0)
        start_pose = None
        if bot.arm is not None and bot.arm.connected:
            p = bot.arm.pose()
            start_pose = (p.x_mm, p.y_mm, p.z_mm, p.r_deg)
        try:
            plan = plan_pick_place(cards[index], move.from_mm, cal, angle_deg=move.from_angle_deg,
                                   others=[c for i, c in enumerate(cards) if i != index], start_pose=start_pose)
        except Refusal as e:
            result = SayResult(pick=pick, place=place, plan=None, refusal=str(e),
                               refusal_kind=f"plan:{e.limit or 'other'}", result={"mode": mode, "moved": False},
                               **base)
            self._show_undo(result)
            self._record(result)
            return
        base["rows"] = tuple(plan_to_rows(plan, cal))
        self.out.print(f"undo: the {card_name(move.card)} goes back to ({move.from_mm[0]:.1f}, "
                       f"{move.from_mm[1]:.1f}) table mm", markup=False)
        if mode == "dry-run":
            outcome = {"mode": mode, "moved": False, "ok": True}
        elif not self._confirm(plan):
            outcome = {"mode": mode, "moved": False, "ok": False, "error": "cancelled: you said no"}
        else:
            from .execute import ExecutionInterrupted

            try:
                res = bot.execute(plan)
            except ExecutionInterrupted as e:
                self._record(SayResult(pick=pick, place=place, plan=plan, refusal=None,
                                       result={"mode": mode, "moved": True, "ok": False, "error": str(e),
                                               "error_type": "ExecutionInterrupted"}, **base))
                self.moves.pop()  # the card is no longer where the move put it
                raise
            outcome = {"mode": mode, "moved": res.steps_done > 0, **res.to_json()}
            if res.ok:
                base["verification"] = bot.verify(plan)
                self.moves.pop()
            else:
                self.failures.add(EXIT_ARM_FAILED)
        result = SayResult(pick=pick, place=place, plan=plan, refusal=None, result=outcome, **base)
        self._show_undo(result)
        self._record(result)

    def _show_undo(self, result) -> None:
        """Shown without the model's pick and place lines (no model chose them: the log keeps them)."""
        self.show(dataclasses.replace(result, pick=None, place=None))


def _is_arm_error(e: Exception) -> bool:
    from .arm.base import ArmError

    return isinstance(e, ArmError)


def history_path() -> Path:
    from .paths import data_dir

    return data_dir() / HISTORY_NAME
