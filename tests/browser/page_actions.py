"""What the browser tests do on the review page: open it with a key, open a queue row, wait for a message."""

from __future__ import annotations

from storage.connection import connect
from storage.tracks import read_tracks
from tests.browser.conftest import Served


def open_app(page: object, served: Served, key: str) -> None:
    """Load /app, enter ``key`` and wait for the queue."""
    page.goto(f"{served.url}/app")
    page.fill("#key", key)
    page.click("#key-save")
    page.wait_for_selector("#queue tbody[data-loaded]")


def open_row(page: object, row: int = 0) -> None:
    """Click queue row ``row`` and wait until its frame is drawn."""
    target = page.locator("#queue tbody tr").nth(row)
    expected = f"{target.get_attribute('data-sequence')}/{target.get_attribute('data-frame')}"
    target.click()
    page.wait_for_function(f"() => document.body.dataset.drawn === {expected!r}")


def open_frame(page: object, sequence_id: str, frame: int) -> None:
    """Click the queue row of ``sequence_id`` frame ``frame`` and wait until it is drawn."""
    page.click(f'#queue tbody tr[data-sequence="{sequence_id}"][data-frame="{frame}"]')
    page.wait_for_function(f"() => document.body.dataset.drawn === {f'{sequence_id}/{frame}'!r}")


def wait_for_message(page: object, start: str) -> str:
    """The page's status line once it starts with ``start``."""
    try:
        page.wait_for_function(f"() => document.getElementById('message').textContent.startsWith({start!r})")
    except Exception as error:  # playwright's TimeoutError: say what the page said instead
        raise AssertionError(f"the page never said {start!r}; it says {page.inner_text('#message')!r}") from error
    return page.inner_text("#message")


def human_reviewed(served: Served, sequence: str) -> list:
    """The committed human-reviewed tracks of ``sim:<sequence>``."""
    return read_tracks(connect(served.store), "sim", sequence, source="human_reviewed")
