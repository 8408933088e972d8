"""The teacher console in headless Chromium against a real learner over a real router."""

from __future__ import annotations

import re
import shutil
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from kobo.common.testing import CHROMIUM, CHROMIUM_ARGS, client_bus, running, wait_until
from kobo.services.learner.config import LearnerConfig
from kobo.services.learner.console.app import ConsoleHub, create_app
from kobo.services.learner.service import LearnerService

TIMEOUT_MS = 15_000

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(shutil.which(CHROMIUM) is None, reason="Debian chromium is not installed"),
]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@contextmanager
def console(router: str, mode: str) -> Iterator[str]:
    """The console app served by uvicorn on a thread; yields its URL."""
    import uvicorn

    with client_bus(router, service="teach") as bus:
        app = create_app(ConsoleHub(bus), mode)
        port = free_port()
        server = uvicorn.Server(
            uvicorn.Config(
                app, host="127.0.0.1", port=port, log_level="warning", timeout_graceful_shutdown=1
            )
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        try:
            assert wait_until(lambda: server.started, timeout_s=10.0), "uvicorn did not start"
            yield f"http://127.0.0.1:{port}/"
        finally:
            server.should_exit = True
            thread.join(timeout=10.0)


def test_console_shows_proposal_and_sends_advice_and_feedback(router: str, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    config = LearnerConfig(
        task="sorting",
        headless=True,
        advice_window_s=60.0,
        feedback_window_s=60.0,
        repeat_s=0.3,
        state_path="",
    )
    service = LearnerService(config)
    with running(service, router), console(router, "AB") as url, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 800, "height": 1280}, has_touch=True)
            page.goto(url)
            page.wait_for_selector("#advice:not(.inactive)", timeout=TIMEOUT_MS)
            latest = httpx.get(url + "api/state", timeout=5.0).json()["proposal"]
            proposed = latest["action_names"][latest["proposed_action"]]
            assert page.inner_text("#proposed") == proposed
            page.wait_for_function(
                "document.getElementById('countdown').textContent.endsWith(' s')",
                timeout=TIMEOUT_MS,
            )
            assert re.fullmatch(r"\d+\.\d s", page.inner_text("#countdown"))
            highlighted = page.locator("button.action.proposed")
            assert highlighted.inner_text() == proposed
            choice = page.locator("button.action:not([disabled]):not(.proposed)").first
            action = int(choice.get_attribute("data-action") or "-1")
            state = service.live.state
            choice.click()
            page.wait_for_selector("#feedback:not(.inactive)", timeout=TIMEOUT_MS)
            assert page.inner_text("#fb-action") == service.live.task.action_names[action]
            page.click("#fb-good")
            assert wait_until(lambda: len(service.accepted) >= 2, timeout_s=10.0)
        finally:
            browser.close()
    kinds = [(i.kind, i.action, i.feedback) for i in list(service.accepted)[:2]]
    assert kinds == [("suggest", action, 0), ("feedback", -1, 1)]
    # Alg. 4 in the learner: +1 for the suggestion and +1 for the good feedback
    assert service.live.learner.advice[0, state, action] == 2.0


def test_console_shows_the_robots_question_with_q_values(router: str) -> None:
    from playwright.sync_api import sync_playwright

    config = LearnerConfig(
        task="sorting",
        confidence="heuristic",
        headless=True,
        advice_window_s=60.0,
        question_window_s=60.0,
        feedback_window_s=60.0,
        repeat_s=0.3,
        state_path="",
    )
    service = LearnerService(config)
    service.live.learner.beta[:] = 1.0  # a confident robot
    service.live.learner.q[0, 0] = [0.0, 5.0, -1.0, -1.0, 0.0, 0.0]  # home: GO-TO-OBJECT
    with running(service, router), console(router, "A") as url, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            page.wait_for_selector("#advice:not(.inactive)", timeout=TIMEOUT_MS)
            assert not page.is_visible("#feedback")  # Mode A: no feedback panel
            page.click("button.action[data-action='2']")  # GO-TO-BOX1, worse by Q
            page.wait_for_selector("#question.show", timeout=TIMEOUT_MS)
            text = page.inner_text("#question-text")
            assert text.startswith("I am not sure if it is a good idea to do GO-TO-BOX1")
            assert "Q(GO-TO-OBJECT)=5.00" in text
            page.click("#qaccept button[data-action='1']")
            # Mode A closes the feedback window at once with f_h = 0
            assert wait_until(lambda: len(service.accepted) >= 3, timeout_s=10.0)
        finally:
            browser.close()
    kinds = [(i.kind, i.action, i.feedback, i.teacher) for i in list(service.accepted)[:3]]
    assert kinds == [
        ("suggest", 2, 0, "console"),
        ("accept", 1, 0, "console"),
        ("feedback", -1, 0, "console-mode-A"),
    ]
    assert service.live.state == 1  # the robot's GO-TO-OBJECT was executed


def test_a_person_who_does_nothing_sees_no_error_and_the_learners_numbers(router: str) -> None:
    """Mode A answers each feedback window once (f_h = 0), however often it is announced."""
    from playwright.sync_api import sync_playwright

    config = LearnerConfig(
        task="sorting",
        headless=True,
        advice_window_s=0.4,
        feedback_window_s=5.0,
        repeat_s=0.02,  # the window is re-announced many times while the answer travels
        state_path="",
    )
    service = LearnerService(config)
    sent: list[tuple[int, int]] = []  # what the page posted, duplicates included
    with (
        running(service, router),
        client_bus(router, service="listener") as listener,
        console(router, "A") as url,
        sync_playwright() as pw,
    ):
        listener.subscribe(
            listener.keys.learner_input,
            lambda i, _k: sent.append((i.episode, i.step)) if i.kind == "feedback" else None,
        )
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            page.wait_for_selector("#advice:not(.inactive)", timeout=TIMEOUT_MS)
            # The page counts as the learner's messages do.
            latest = httpx.get(url + "api/state", timeout=5.0).json()["proposal"]
            page.wait_for_function(
                f"document.getElementById('info').textContent.includes("
                f"'episode {latest['episode']} · step ')",
                timeout=TIMEOUT_MS,
            )
            # Nobody touches anything for three steps.
            windows = 3
            assert wait_until(
                lambda: sum(i.kind == "feedback" for i in service.accepted) >= windows,
                timeout_s=30.0,
            )
            assert wait_until(lambda: service.live.step >= windows or service.episodes_done > 0)
            assert service.errors == 0, "the person was shown an input error"
            assert not page.is_visible("#toast")
            assert len(sent) == len(set(sent)), f"a window was answered twice: {sent}"
        finally:
            browser.close()
    assert all(i.teacher == "console-mode-A" for i in service.accepted if i.kind == "feedback")


def test_the_greyed_feedback_panel_shows_no_frozen_countdown(router: str) -> None:
    from playwright.sync_api import sync_playwright

    config = LearnerConfig(
        task="sorting",
        headless=True,
        advice_window_s=60.0,
        feedback_window_s=60.0,
        repeat_s=0.3,
        state_path="",
    )
    service = LearnerService(config)
    with running(service, router), console(router, "AB") as url, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 800, "height": 1280})
            page.goto(url)
            page.wait_for_selector("#advice:not(.inactive)", timeout=TIMEOUT_MS)
            page.click("#dontknow")  # the proposal is executed, then feedback is asked for
            page.wait_for_selector("#feedback:not(.inactive)", timeout=TIMEOUT_MS)
            page.wait_for_function(
                "document.getElementById('fb-countdown').textContent.endsWith(' s')",
                timeout=TIMEOUT_MS,
            )
            page.click("#fb-good")
            # greyed until the next feedback window (the next advice window is long)
            page.wait_for_selector("#feedback.inactive", timeout=TIMEOUT_MS)
            assert wait_until(lambda: service.live.step >= 1, timeout_s=10.0)
            assert page.is_visible("#feedback.inactive")  # re-announcements did not revive it
            assert page.inner_text("#fb-countdown") == "–"
            assert page.inner_text("#fb-action") == "–"
        finally:
            browser.close()
