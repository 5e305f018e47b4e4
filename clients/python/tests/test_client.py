"""Tests of radlab_client.

The offline tests (PNG decoder, BLAKE3, box arrays) always run. The
server tests run against a real radlab server named by the environment
(``cargo test -p radlab-server --test e2e -- python_client::`` sets it up):

- ``RADLAB_URL``, ``RADLAB_TOKEN`` (a read-only token);
- ``RADLAB_EXPECT``: a JSON object ``{"dataset_id", "train_sequence_id",
  "val_sequence_id", "width_px", "versions": {sequence_id: radlab-json
  export path}}``;
- ``RADLAB_DOWNLOAD_DIR`` (optional): where the downloads go, for the
  harness to check;
- ``RADLAB_TEST_BLAKE3_VECTORS`` (optional): ``{length: hex}`` of the
  input ``bytes(i % 251 for i in range(length))``, computed by the Rust
  ``blake3`` crate.
"""

import http.server
import io
import json
import os
import shutil
import socketserver
import struct
import tempfile
import threading
import unittest
import urllib.request
import zlib

import numpy as np

import radlab_client
from radlab_client import Client, DownloadError, PngError, RadlabError, blake3_hex, decode_png
from radlab_client._blake3 import Blake3
from radlab_client.torch import RadarDataset, collate

URL = os.environ.get("RADLAB_URL")
TOKEN = os.environ.get("RADLAB_TOKEN")
EXPECT = json.loads(os.environ["RADLAB_EXPECT"]) if os.environ.get("RADLAB_EXPECT") else None


def _vector_input(n):
    return bytes(i % 251 for i in range(n))


# -- offline -------------------------------------------------------------------


class Blake3Test(unittest.TestCase):
    def test_known_vectors(self):
        # The BLAKE3 reference's own values (empty input, "abc", and the
        # official test-vector inputs of 1 and 102400 bytes).
        self.assertEqual(
            blake3_hex(b""), "af1349b9f5f9a1a6a0404dea36dcc9499bcb25c9adc112b7cc9a93cae41f3262")
        self.assertEqual(
            blake3_hex(b"abc"), "6437b3ac38465133ffb63b75273a8db548c558465d79db03fd359c6cd5bd9d85")
        self.assertEqual(
            blake3_hex(_vector_input(1)),
            "2d3adedff11b61f14c886e35afa036736dcd87a74d27b5c1510225d0f592e213")
        self.assertEqual(
            blake3_hex(_vector_input(102400)),
            "bc3e3d41a1146b069abffad3c0d44860cf664390afce4d9661f7902e7943e085")

    def test_vectors_of_the_rust_crate(self):
        raw = os.environ.get("RADLAB_TEST_BLAKE3_VECTORS")
        if not raw:
            self.skipTest("RADLAB_TEST_BLAKE3_VECTORS not set (the Rust harness sets it)")
        vectors = json.loads(raw)
        self.assertGreater(len(vectors), 10)
        for n, want in vectors.items():
            self.assertEqual(blake3_hex(_vector_input(int(n))), want, "length %s" % n)

    def test_incremental_updates_equal_one_shot(self):
        data = _vector_input(5000)
        for step in (1, 63, 64, 65, 1000, 1024, 1025):
            h = Blake3()
            for i in range(0, len(data), step):
                h.update(data[i:i + step])
            self.assertEqual(h.hexdigest(), blake3_hex(data), "step %d" % step)


def _encode_png(img, filters, colour_type=0):
    """A PNG of an (H, W) uint8 array whose row y uses filter
    ``filters[y % len(filters)]`` (written here so every filter is tested)."""
    h, w = img.shape
    raw = bytearray()
    prev = [0] * w
    for y in range(h):
        row = [int(v) for v in img[y]]
        t = filters[y % len(filters)]
        out = []
        for x in range(w):
            a = row[x - 1] if x > 0 else 0
            b = prev[x]
            c = prev[x - 1] if x > 0 else 0
            if t == 0:
                pred = 0
            elif t == 1:
                pred = a
            elif t == 2:
                pred = b
            elif t == 3:
                pred = (a + b) // 2
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
            out.append((row[x] - pred) & 0xFF)
        raw.append(t)
        raw.extend(out)
        prev = row

    def chunk(kind, body):
        return (struct.pack(">I", len(body)) + kind + body
                + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, colour_type, 0, 0, 0)
    comp = zlib.compress(bytes(raw))
    # Two IDAT chunks: a decoder must join them.
    half = len(comp) // 2
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", comp[:half])
            + chunk(b"IDAT", comp[half:]) + chunk(b"IEND", b""))


class PngTest(unittest.TestCase):
    def setUp(self):
        rng = np.random.default_rng(7)
        img = rng.integers(0, 40, size=(37, 53), dtype=np.uint8)
        img[10:20, 5:40] += 200  # wraps in the filters' arithmetic
        self.img = img

    def test_every_filter_type(self):
        for filters in ([0], [1], [2], [3], [4], [0, 1, 2, 3, 4]):
            got = decode_png(_encode_png(self.img, filters))
            self.assertEqual(got.dtype, np.uint8)
            np.testing.assert_array_equal(got, self.img, "filters %s" % filters)

    def test_matches_pillow(self):
        try:
            from PIL import Image
        except ImportError:
            self.skipTest("Pillow not installed")
        for level in (0, 6, 9):
            b = io.BytesIO()
            Image.fromarray(self.img).save(b, "PNG", compress_level=level)
            np.testing.assert_array_equal(decode_png(b.getvalue()), self.img)

    def test_rejects_what_it_cannot_read(self):
        good = _encode_png(self.img, [4])
        bad = bytearray(good)
        bad[40] ^= 0xFF  # inside the first IDAT: CRC mismatch
        with self.assertRaisesRegex(PngError, "CRC"):
            decode_png(bytes(bad))
        with self.assertRaisesRegex(PngError, "signature"):
            decode_png(b"GIF89a" + good[6:])
        rgb = _encode_png(self.img, [0], colour_type=2)
        with self.assertRaisesRegex(PngError, "greyscale"):
            decode_png(rgb)
        with self.assertRaises(PngError):
            decode_png(good[:-20])


class BoxesTest(unittest.TestCase):
    def test_boxes_array(self):
        s = {"boxes": [
            {"x": 1.0, "y": -2.0, "l": 4.5, "w": 1.9, "yaw": 0.25, "class": "Car"},
            {"x": 3.0, "y": 4.0, "l": 10.0, "w": 2.5, "yaw": -3.0, "class": "Misc"},
        ]}
        b = Client.boxes(s)
        self.assertEqual(b.shape, (2, 5))
        np.testing.assert_array_equal(b[1], [3.0, 4.0, 10.0, 2.5, -3.0])
        self.assertEqual(Client.boxes({"boxes": []}).shape, (0, 5))

    def test_urls(self):
        c = Client("http://h:1/api/v1/", "t")
        self.assertEqual(c.url("/datasets"), "http://h:1/api/v1/datasets")
        self.assertEqual(c.url("/api/v1/radar-scans/5/cartesian.png?undistort=none", {"a": 1}),
                         "http://h:1/api/v1/radar-scans/5/cartesian.png?undistort=none&a=1")
        self.assertEqual(c.url("/x", {"a": None, "b": "c d"}), "http://h:1/api/v1/x?b=c+d")


# -- against a server ----------------------------------------------------------


class _CuttingProxy:
    """A local HTTP proxy to the server that sends only the first
    ``cut_bytes`` of the body of its first ``cuts`` GET answers, then drops
    the connection (an interrupted download)."""

    def __init__(self, upstream, cut_bytes, cuts=1):
        self.upstream = upstream.rstrip("/")
        self.cut_bytes = cut_bytes
        self.cuts = cuts
        self.seen = []
        proxy = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_GET(self):
                headers = {k: v for k, v in self.headers.items() if k.lower() != "host"}
                proxy.seen.append(headers.get("Range"))
                req = urllib.request.Request(proxy.upstream + self.path, headers=headers)
                try:
                    r = urllib.request.urlopen(req)
                except urllib.error.HTTPError as e:
                    r = e
                body = r.read()
                cut = proxy.cuts > 0
                if cut:
                    proxy.cuts -= 1
                self.send_response(r.status if hasattr(r, "status") else r.code)
                for k, v in r.headers.items():
                    if k.lower() not in ("transfer-encoding", "connection", "content-length"):
                        self.send_header(k, v)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Connection", "close")
                self.end_headers()
                self.wfile.write(body[: proxy.cut_bytes] if cut else body)
                self.wfile.flush()
                self.close_connection = True

        self.server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.url = "http://127.0.0.1:%d" % self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@unittest.skipUnless(URL and TOKEN and EXPECT, "RADLAB_URL, RADLAB_TOKEN, RADLAB_EXPECT not set")
class ServerTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.c = Client(URL, TOKEN)
        cls.ds_id = int(EXPECT["dataset_id"])
        cls.dir = os.environ.get("RADLAB_DOWNLOAD_DIR") or tempfile.mkdtemp(prefix="radlab-client-")
        os.makedirs(cls.dir, exist_ok=True)
        cls.expected = {}
        for sid, path in EXPECT["versions"].items():
            with open(path) as f:
                doc = json.load(f)
            cls.expected[int(sid)] = {s["timestamp_us"]: s.get("boxes", []) for s in doc["scans"]}

    def test_me_is_read_only(self):
        me = self.c.me()
        self.assertTrue(me["read_only"], me)

    def test_datasets_and_dataset(self):
        ds = self.c.datasets()
        mine = [d for d in ds if d["id"] == self.ds_id]
        self.assertEqual(len(mine), 1, ds)
        d = self.c.dataset(self.ds_id)
        self.assertEqual(d["status"], "ready", d)
        self.assertIsInstance(d["manifest"], dict)
        self.assertIn("manifest_blake3", d)
        self.assertEqual(
            {(it["sequence_id"], it["split"]) for it in d["items"]},
            {(EXPECT["train_sequence_id"], "train"), (EXPECT["val_sequence_id"], "val")},
        )
        self.assertGreater(d["samples"]["train"], 0)
        self.assertGreater(d["samples"]["val"], 0)
        with self.assertRaises(RadlabError) as e:
            self.c.dataset(10 ** 9)
        self.assertEqual(e.exception.status, 404)

    def test_samples_pages_filters_and_boxes(self):
        d = self.c.dataset(self.ds_id)
        every = list(self.c.samples(self.ds_id))
        self.assertEqual(len(every), sum(d["samples"].values()))
        # Small pages: the generator walks every page, same samples.
        paged = list(self.c.samples(self.ds_id, page_size=3))
        self.assertEqual([s["ordinal"] for s in paged], [s["ordinal"] for s in every])
        self.assertEqual(len({s["ordinal"] for s in every}), len(every))
        for split, sid in (("train", EXPECT["train_sequence_id"]), ("val", EXPECT["val_sequence_id"])):
            ss = list(self.c.samples(self.ds_id, split=split))
            self.assertEqual(len(ss), d["samples"][split])
            self.assertTrue(all(s["split"] == split and s["sequence_id"] == sid for s in ss))
        # The boxes are the version's, as radlab-json exports it.
        n = 0
        for s in every:
            want = self.expected[s["sequence_id"]][s["timestamp_us"]]
            got = self.c.boxes(s)
            self.assertEqual(len(got), s["num_boxes"])
            self.assertEqual(len(got), len(want), s["timestamp_us"])
            ref = Client.boxes({"boxes": want})
            np.testing.assert_allclose(got, ref, atol=1e-9)
            self.assertEqual([b["class"] for b in s["boxes"]], [b["class"] for b in want])
            n += len(got)
        self.assertGreater(n, 0)
        # A filter value no sample has.
        self.assertEqual(list(self.c.samples(self.ds_id, weather="no-such-weather")), [])

    def test_image(self):
        s = next(self.c.samples(self.ds_id, split="train"))
        img = self.c.image(s)
        w = EXPECT["width_px"]
        self.assertEqual(img.shape, (w, w))
        self.assertEqual(img.dtype, np.uint8)
        self.assertGreater(float(img.std()), 1.0)
        builtin = Client(URL, TOKEN, png_decoder="builtin").image(s)
        np.testing.assert_array_equal(builtin, img)
        try:
            import PIL  # noqa: F401
        except ImportError:
            pass
        else:
            np.testing.assert_array_equal(Client(URL, TOKEN, png_decoder="pillow").image(s), img)

    def test_radar_dataset(self):
        ds = RadarDataset(self.c, self.ds_id, "train", frames=2)
        self.assertEqual(len(ds), self.c.dataset(self.ds_id)["samples"]["train"])
        self.assertGreaterEqual(len(ds), 3)
        w = EXPECT["width_px"]
        items = [ds[i] for i in range(3)]
        for i, it in enumerate(items):
            self.assertEqual(it["image"].shape, (2, w, w))
            self.assertEqual(it["image"].dtype, np.uint8)
            self.assertEqual(it["boxes"].dtype, np.float32)
            self.assertEqual(it["boxes"].shape, (len(ds.samples[i]["boxes"]), 5))
            self.assertEqual(it["timestamp_us"], ds.samples[i]["timestamp_us"])
            want = Client.boxes({"boxes": self.expected[EXPECT["train_sequence_id"]][it["timestamp_us"]]})
            np.testing.assert_allclose(it["boxes"], want.astype(np.float32))
            self.assertEqual(it["T_current_previous"].shape, (1, 4, 4))
            self.assertTrue(np.isfinite(it["T_current_previous"]).all())
        # The first sample of the sequence has no previous scan: padded.
        self.assertEqual(items[0]["valid_frames"], 1)
        np.testing.assert_array_equal(items[0]["image"][0], items[0]["image"][1])
        # Later samples: the previous frame is the previous sample's scan.
        self.assertEqual(items[1]["valid_frames"], 2)
        np.testing.assert_array_equal(items[1]["image"][0], items[0]["image"][1])
        np.testing.assert_array_equal(items[2]["image"][0], items[1]["image"][1])
        # The ego moved between scans: the relative pose is not identity.
        t = items[2]["T_current_previous"][0]
        np.testing.assert_allclose(t[3], [0, 0, 0, 1])
        np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-9)
        self.assertGreater(np.linalg.norm(t[:3, 3]), 0.01)
        self.assertEqual(ds[-1]["timestamp_us"], ds.samples[-1]["timestamp_us"])
        with self.assertRaises(IndexError):
            ds[len(ds)]
        batch = collate(items)
        self.assertEqual(tuple(batch["image"].shape), (3, 2, w, w))
        self.assertEqual(len(batch["boxes"]), 3)

    def test_read_only_token_cannot_write(self):
        with self.assertRaises(RadlabError) as e:
            self.c.create_dataset("nope", [], split={"train": [], "val": [], "test": []})
        self.assertEqual(e.exception.status, 403)
        self.assertEqual(e.exception.code, "forbidden")

    def _full_download(self, name):
        path = os.path.join(self.dir, name)
        r = self.c.download_export(self.ds_id, "radlab-json", path)
        return path, r

    def test_download_and_resume(self):
        path, r = self._full_download("dataset-radlab-json.tar")
        self.assertEqual(r["verified"], "blake3", r)
        self.assertEqual(r["resumed_from"], 0)
        size = os.path.getsize(path)
        self.assertEqual(r["bytes"], size)
        self.assertGreater(size, 1024)
        with open(path, "rb") as f:
            full = f.read()
        self.assertEqual(full[257:262], b"ustar")  # a tar
        self.assertEqual(r["blake3"], blake3_hex(full))
        if r["etag"] is not None:  # absent while the export was still being built
            self.assertEqual('"%s"' % r["blake3"], r["etag"])
        built = [e for e in self.c.dataset(self.ds_id).get("exports", []) if e["format"] == "radlab-json"]
        if built:
            self.assertEqual((built[0]["blake3"], built[0]["size_bytes"]), (r["blake3"], size))
        self.assertFalse(os.path.exists(path + ".part"))

        # A partial file at the path: resumed with a Range request.
        half = size // 2
        p2 = os.path.join(self.dir, "resumed.tar")
        with open(p2, "wb") as f:
            f.write(full[:half])
        r2 = self.c.download_export(self.ds_id, "radlab-json", p2)
        self.assertEqual(r2["resumed_from"], half)
        self.assertEqual(r2["requests"], 1)
        self.assertEqual(r2["verified"], "blake3")
        with open(p2, "rb") as f:
            self.assertEqual(f.read(), full)

        # A complete file: the range past its end is not satisfiable (416);
        # the file is verified and kept.
        r3 = self.c.download_export(self.ds_id, "radlab-json", p2)
        self.assertEqual((r3["resumed_from"], r3["verified"]), (size, "blake3"))
        with open(p2, "rb") as f:
            self.assertEqual(f.read(), full)

        # A partial file with wrong bytes: the hash check refuses it and
        # removes it; the next call downloads it whole.
        bad = bytearray(full[:half])
        bad[half // 2] ^= 0xFF
        with open(p2, "wb") as f:
            f.write(bytes(bad))
        with self.assertRaisesRegex(DownloadError, "BLAKE3"):
            self.c.download_export(self.ds_id, "radlab-json", p2)
        self.assertFalse(os.path.exists(p2) or os.path.exists(p2 + ".part"))
        r4 = self.c.download_export(self.ds_id, "radlab-json", p2)
        self.assertEqual(r4["resumed_from"], 0)
        with open(p2, "rb") as f:
            self.assertEqual(f.read(), full)

        # A part recorded under another ETag: If-Range does not match, the
        # server sends the whole file, which replaces the part.
        p5 = os.path.join(self.dir, "stale.tar")
        with open(p5 + ".part", "wb") as f:
            f.write(b"x" * half)
        with open(p5 + ".part.json", "w") as f:
            json.dump({"etag": '"%s"' % ("0" * 64), "total": size}, f)
        r5 = self.c.download_export(self.ds_id, "radlab-json", p5)
        self.assertEqual(r5["verified"], "blake3")
        with open(p5, "rb") as f:
            self.assertEqual(f.read(), full)

    def test_interrupted_download_resumes_by_itself(self):
        _, r = self._full_download("reference.tar")
        size = r["bytes"]
        proxy = _CuttingProxy(URL, cut_bytes=size // 3, cuts=2)
        try:
            c = Client(proxy.url, TOKEN)
            path = os.path.join(self.dir, "interrupted.tar")
            got = c.download_export(self.ds_id, "radlab-json", path)
        finally:
            proxy.close()
        self.assertEqual(got["verified"], "blake3")
        self.assertEqual(got["blake3"], r["blake3"])
        # Three requests: the whole file (cut), a range from the first cut
        # (cut again), the rest.
        self.assertEqual(proxy.seen[0], None)
        self.assertEqual(proxy.seen[1], "bytes=%d-" % (size // 3))
        self.assertEqual(len(proxy.seen), 3, proxy.seen)
        self.assertEqual(got["requests"], 3)


if __name__ == "__main__":
    unittest.main()
