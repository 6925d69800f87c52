"""`cardbot data blocks --download` against a real HTTP server on 127.0.0.1."""

import gzip
import http.server
import threading
from functools import partial

import pytest
import typer
from typer.testing import CliRunner

from cardbot.cli import data_cmd
from cardbot.data.download import DownloadError, download_blocks


@pytest.fixture()
def server(tmp_path):
    root = tmp_path / "srv" / "Data"
    root.mkdir(parents=True)
    for name in ("trainset.json.gz", "devset.json.gz", "testset.json.gz"):
        (root / name).write_bytes(gzip.compress(b'{"decoration": "digit", "name": "%s"}\n' % name.encode()))
    (root / "junk.json.gz").write_bytes(b"<html>")
    handler = partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path / "srv"))
    handler.log_message = lambda *a, **k: None
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/Data/", root
    httpd.shutdown()


def test_download_fetches_the_three_files(server, tmp_path):
    url, root = server
    paths = download_blocks(tmp_path / "out", url)
    assert [p.name for p in paths] == ["trainset.json.gz", "devset.json.gz", "testset.json.gz"]
    for p in paths:
        assert p.read_bytes() == (root / p.name).read_bytes()


def test_missing_file_and_bad_server_give_clear_errors(server, tmp_path):
    url, root = server
    (root / "testset.json.gz").unlink()
    with pytest.raises(DownloadError, match="HTTP 404"):
        download_blocks(tmp_path / "out", url)
    with pytest.raises(DownloadError, match="cannot connect"):
        download_blocks(tmp_path / "out2", "http://127.0.0.1:9/", splits=("dev",), timeout_s=2)


def test_non_gzip_body_is_refused(server, tmp_path, monkeypatch):
    url, root = server
    (root / "devset.json.gz").write_bytes(b"<html>not found</html>")
    with pytest.raises(DownloadError, match="not a gzip"):
        download_blocks(tmp_path / "out", url, splits=("dev",))


def test_cli_uses_the_environment_url(server, tmp_path):
    url, _ = server
    app = typer.Typer()
    app.command("noop")(lambda: None)
    data_cmd.register(app)
    r = CliRunner().invoke(app, ["data", "blocks", "--download", str(tmp_path / "d")], env={"CARDBOT_BLOCKS_URL": url})
    assert r.exit_code == 0, r.output
    assert (tmp_path / "d" / "devset.json.gz").is_file()
    r = CliRunner().invoke(app, ["data", "blocks", "--download", str(tmp_path / "e"), "--base-url", url + "nope/"])
    assert r.exit_code == 4 and "HTTP 404" in r.output
