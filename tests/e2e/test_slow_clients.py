"""A slow client holds nothing another request needs."""

import base64
import threading

import httpx
import pytest

pytestmark = pytest.mark.e2e
TUS = {"Tus-Resumable": "1.0.0"}
WAIT_SECONDS = 60
"""Only a broken server makes the upload wait this long: it is no timing bound."""


def test_a_slowly_streamed_chunk_does_not_hold_up_other_writes(server):
    uploads = f"{server}/api/v1/nodes/lab-store/uploads"
    name = base64.b64encode(b"slow.bin").decode()
    created = httpx.post(
        uploads,
        headers={
            **TUS,
            **server.headers,
            "Upload-Length": "64",
            "Upload-Metadata": f"filename {name}",
        },
    )
    assert created.status_code == 201, created.text
    first_half_sent, other_write_done = threading.Event(), threading.Event()
    answers: dict[str, httpx.Response] = {}

    def body():
        yield b"a" * 32
        first_half_sent.set()
        # the rest of the chunk comes only once another client has written
        other_write_done.wait(WAIT_SECONDS)
        yield b"b" * 32

    def upload() -> None:
        answers["patch"] = httpx.patch(
            f"{server}{created.headers['location']}",
            content=body(),
            headers={
                **TUS,
                **server.headers,
                "Upload-Offset": "0",
                "Content-Type": "application/offset+octet-stream",
            },
            timeout=WAIT_SECONDS + 30,
        )

    uploading = threading.Thread(target=upload)
    uploading.start()
    try:
        assert first_half_sent.wait(WAIT_SECONDS)
        answers["post"] = httpx.post(
            f"{server}/api/v1/nodes",
            json={"id": "written-meanwhile", "name": "Meanwhile"},
            headers=server.headers,
        )
    finally:
        other_write_done.set()
        uploading.join()
    assert answers["post"].status_code == 201, answers["post"].text
    assert answers["patch"].status_code == 204, answers["patch"].text
    assert answers["patch"].headers["upload-offset"] == "64"
