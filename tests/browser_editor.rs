//! The label editor and review mode in a real headless Chromium over
//! WebDriver, against the real binary on one small simulated drive: draw a
//! box with the mouse, move and rotate it with keys, undo and redo, set
//! keyframes and interpolate a vehicle's track, reload, a conflict between
//! two sessions, a viewer who cannot edit, review keys. Plus the editor's
//! overlays over HTTP: the lidar points in the radar frame and the motion
//! view.
//!
//! `RADLAB_SCREENSHOT_DIR=docs/screenshots` writes editor.png,
//! review.png and queue.png there (the README's figures).

use crate::{browser_support, common};

use std::time::{Duration, Instant};

use browser_support::{console_errors, session, start_chromedriver};
use common::{Env, client_with_token};
use serde_json::{Value, json};
use thirtyfour::prelude::*;

async fn js(driver: &WebDriver, script: &str) -> Value {
    driver.execute(script, vec![]).await.unwrap().json().clone()
}

/// Waits (at most 30 s) until `cond` holds of the page.
async fn wait_for(driver: &WebDriver, what: &str, script: &str) {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if js(driver, script).await.as_bool() == Some(true) {
            return;
        }
        let err = js(
            driver,
            "const e = document.getElementById('editor-error'); return e ? e.textContent : null;",
        )
        .await;
        assert!(
            Instant::now() < deadline,
            "never: {what} (editor error: {err:?})"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn wait_ready(driver: &WebDriver, hash: &str) {
    wait_for(
        driver,
        &format!("page {hash} ready"),
        &format!("return document.body.getAttribute('data-ready') === {hash:?};"),
    )
    .await;
}

/// Opens `hash` signed in with `token` (the token as the sign-in form
/// stores it), from a fresh page load.
async fn open_as(driver: &WebDriver, base: &str, token: &str, hash: &str) {
    driver.goto(format!("{base}/#/")).await.unwrap();
    driver
        .execute(
            "sessionStorage.setItem('radlab-token', arguments[0]);",
            vec![json!(token)],
        )
        .await
        .unwrap();
    driver.goto(format!("{base}/{hash}")).await.unwrap();
    driver.refresh().await.unwrap();
    wait_ready(driver, hash).await;
    wait_for(
        driver,
        "radar image drawn",
        "const c = document.getElementById('radar-canvas'); return !!c && c.getAttribute('data-loaded') === '1';",
    )
    .await;
}

async fn go(driver: &WebDriver, hash: &str) {
    driver
        .execute("location.hash = arguments[0];", vec![json!(hash)])
        .await
        .unwrap();
    wait_ready(driver, hash).await;
}

async fn saves(driver: &WebDriver) -> i64 {
    js(
        driver,
        "return Number(document.getElementById('editor').getAttribute('data-saves') || 0);",
    )
    .await
    .as_i64()
    .unwrap()
}

/// Waits until the editor reports a server write after `before` and nothing
/// pending.
async fn wait_saved(driver: &WebDriver, before: i64) {
    wait_for(
        driver,
        &format!("a save after #{before}"),
        &format!(
            "const e = document.getElementById('editor'); return Number(e.getAttribute('data-saves') || 0) > {before} && document.getElementById('save-state').getAttribute('data-state') === 'saved';"
        ),
    )
    .await;
}

async fn keys(driver: &WebDriver, k: impl Into<TypingData>) {
    driver
        .find(By::Tag("body"))
        .await
        .unwrap()
        .send_keys(k)
        .await
        .unwrap();
}

async fn get(client: &reqwest::Client, url: &str) -> Value {
    let r = client.get(url).send().await.unwrap();
    let status = r.status();
    let v: Value = r.json().await.unwrap();
    assert!(status.is_success(), "GET {url}: {status} {v}");
    v
}

fn find_box<'a>(scan: &'a Value, box_id: &str) -> &'a Value {
    scan["boxes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|b| b["box_id"] == box_id)
        .unwrap_or_else(|| panic!("box {box_id} not in {scan}"))
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The editor's image geometry (geometry.js IMAGE: 640 px at 0.2384 m/px,
/// shown at 720 px by editor.js, no pan): radar-frame metres to page pixels
/// of the overlay.
const RES_M: f64 = 0.2384;
const SCALE: f64 = 720.0 / 640.0;
fn to_screen(x: f64, y: f64, origin: (f64, f64)) -> (f64, f64) {
    let c = (640.0 / 2.0 - 0.5) * RES_M;
    let u = (y + c) / RES_M + 0.5;
    let v = (c - x) / RES_M + 0.5;
    (origin.0 + u * SCALE, origin.1 + v * SCALE)
}
fn to_metric(sx: f64, sy: f64, origin: (f64, f64)) -> (f64, f64) {
    let c = (640.0 / 2.0 - 0.5) * RES_M;
    let u = (sx - origin.0) / SCALE;
    let v = (sy - origin.1) / SCALE;
    (c - (v - 0.5) * RES_M, (u - 0.5) * RES_M - c)
}

fn decode_grey(png_bytes: &[u8]) -> (usize, Vec<u8>) {
    let dec = png::Decoder::new(std::io::Cursor::new(png_bytes));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Grayscale);
    buf.truncate(info.buffer_size());
    (info.width as usize, buf)
}

fn inside(b: &Value, x: f64, y: f64, margin_m: f64) -> bool {
    let (s, c) = f(&b["yaw"]).sin_cos();
    let (dx, dy) = (x - f(&b["x"]), y - f(&b["y"]));
    let a = dx * c + dy * s;
    let d = -dx * s + dy * c;
    a.abs() <= f(&b["l"]) / 2.0 + margin_m && d.abs() <= f(&b["w"]) / 2.0 + margin_m
}

/// The editor's overlays over HTTP. Motion view: on the simulated drive
/// (truth boxes with their velocities), the ego-compensated difference keeps
/// the returns of moving vehicles and removes most of the static clutter,
/// relative to the raw image. Lidar overlay: pairs of f32, at most
/// `max_points`, most of them on the radar image's extent.
async fn check_overlays(
    client: &reqwest::Client,
    api: &dyn Fn(&str) -> String,
    scans: &[Value],
    truth: i64,
) {
    let (mut moving_raw, mut moving_motion, mut static_raw, mut static_motion) =
        (0.0, 0.0, 0.0, 0.0);
    for scan in &scans[1..6] {
        let id = scan["id"].as_i64().unwrap();
        let q = format!("resolution_m={RES_M}&width_px=640");
        let raw = client
            .get(api(&format!("/radar-scans/{id}/cartesian.png?{q}")))
            .send()
            .await
            .unwrap();
        assert!(raw.status().is_success());
        let (w, raw) = decode_grey(&raw.bytes().await.unwrap());
        let m = client
            .get(api(&format!("/radar-scans/{id}/motion.png?{q}")))
            .send()
            .await
            .unwrap();
        assert!(m.status().is_success(), "{}", m.text().await.unwrap());
        assert!(
            m.headers()
                .contains_key("x-radlab-motion-reference-scan-id")
        );
        let (w2, motion) = decode_grey(&m.bytes().await.unwrap());
        assert_eq!((w, w2), (640, 640));
        let boxes = get(
            client,
            &api(&format!("/radar-scans/{id}/boxes?version={truth}")),
        )
        .await;
        let boxes = boxes["boxes"].as_array().unwrap().clone();
        let c = (640.0 / 2.0 - 0.5) * RES_M;
        for row in 0..w {
            for col in 0..w {
                let (x, y) = (c - row as f64 * RES_M, -c + col as f64 * RES_M);
                let (r, mo) = (raw[row * w + col] as f64, motion[row * w + col] as f64);
                let hit = boxes.iter().find(|b| inside(b, x, y, 0.5));
                match hit {
                    Some(b) => {
                        let v = f(&b["vx"]).hypot(f(&b["vy"]));
                        if v > 3.0 {
                            moving_raw += r;
                            moving_motion += mo;
                        }
                    }
                    None if boxes.iter().all(|b| !inside(b, x, y, 3.0)) => {
                        static_raw += r;
                        static_motion += mo;
                    }
                    None => {}
                }
            }
        }
    }
    assert!(
        moving_raw > 0.0 && static_raw > 0.0,
        "the drive has moving vehicles and clutter"
    );
    let kept_moving = moving_motion / moving_raw;
    let kept_static = static_motion / static_raw;
    eprintln!(
        "motion view keeps {kept_moving:.3} of moving-vehicle returns, {kept_static:.3} of static clutter"
    );
    // Measured 0.249 and 0.090 (a vehicle overlaps its own previous
    // position, so not all of its returns survive; compensated clutter
    // mostly cancels): moving vehicles stand out ~2.8 times more than in
    // the raw image.
    assert!(
        kept_static < 0.15,
        "static clutter goes dark: {kept_static:.3} of raw"
    );
    assert!(
        kept_moving > 2.0 * kept_static,
        "moving vehicles stay bright relative to clutter: {kept_moving:.3} vs {kept_static:.3} of raw"
    );

    let id = scans[2]["id"].as_i64().unwrap();
    let r = client
        .get(api(&format!(
            "/radar-scans/{id}/lidar-points?max_points=500"
        )))
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success());
    let n: usize = r.headers()["x-radlab-num-points"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(r.headers().contains_key("x-radlab-lidar-frame-id"));
    let bytes = r.bytes().await.unwrap();
    assert_eq!(bytes.len(), 8 * n);
    assert!(n > 0 && n <= 500, "{n} points");
    let xy: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    let near = xy
        .chunks_exact(2)
        .filter(|p| p[0].hypot(p[1]) < 100.0)
        .count();
    assert!(
        near * 2 > n,
        "most lidar points within 100 m of the radar: {near} of {n}"
    );
    let r = client
        .get(api(&format!("/radar-scans/{id}/lidar-points?max_points=0")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn editor_draws_edits_interpolates_resolves_conflicts_and_reviews() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let truth = env.import_truth(&seq_dir, sid);
    let ann = env.add_user("ann", "annotator");
    let ann2 = env.add_user("bea", "annotator");
    let viewer = env.add_user("vic", "viewer");
    let server = env.serve(&[]);
    let admin = server.client();
    let api = |p: &str| server.api(p);
    let c_ann = client_with_token(&ann);

    let scans = get(
        &admin,
        &api(&format!("/sequences/{sid}/radar-scans?limit=100")),
    )
    .await;
    let scans = scans["items"].as_array().unwrap().clone();
    assert!(scans.len() >= 7, "{} scans", scans.len());
    let ts = |i: usize| scans[i]["timestamp_us"].as_i64().unwrap();

    check_overlays(&admin, &api, &scans, truth).await;

    // A draft of the truth, as the annotator.
    let r = c_ann
        .post(api(&format!("/label-versions/{truth}/drafts")))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let draft = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
    let scan_url = |i: usize| api(&format!("/label-versions/{draft}/scans/{}", ts(i)));

    // A moving vehicle on scans 0..=4; its boxes on 1..=3 deleted (the
    // lidar missed it there), to be interpolated from keyframes.
    let s0 = get(&admin, &scan_url(0)).await;
    let mut track = None;
    'cand: for b in s0["boxes"].as_array().unwrap() {
        // Moving, and on the image (±76 m) with room to spare on 0 and 4.
        let on_image = |b: &Value| f(&b["x"]).abs() < 55.0 && f(&b["y"]).abs() < 55.0;
        if f(&b["vx"]).hypot(f(&b["vy"])) < 3.0 || !on_image(b) {
            continue;
        }
        let t = b["track_id"].as_str().unwrap().to_string();
        for i in 1..=4 {
            let s = get(&admin, &scan_url(i)).await;
            let Some(bi) = s["boxes"]
                .as_array()
                .unwrap()
                .iter()
                .find(|x| x["track_id"] == t.as_str())
            else {
                continue 'cand;
            };
            if i == 4 && !on_image(bi) {
                continue 'cand;
            }
        }
        track = Some(t);
        break;
    }
    let track = track.expect("a moving vehicle seen on scans 0 to 4");
    for i in 1..=3 {
        let s = get(&admin, &scan_url(i)).await;
        let id = s["boxes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["track_id"] == track.as_str())
            .unwrap()["box_id"]
            .clone();
        let r = c_ann
            .patch(scan_url(i))
            .header("If-Match", s["etag"].as_str().unwrap())
            .json(&json!({"ops": [{"op": "delete", "box_id": id}]}))
            .send()
            .await
            .unwrap();
        assert!(r.status().is_success(), "{}", r.text().await.unwrap());
    }

    let (_chromedriver, driver_url) = start_chromedriver();
    let (a, _pa) = session(&driver_url, (1180, 1000)).await;
    let (b, _pb) = session(&driver_url, (1180, 1000)).await;
    let shots = std::env::var_os("RADLAB_SCREENSHOT_DIR").map(std::path::PathBuf::from);
    let base = server.url.clone();
    let edit_hash = |i: usize| format!("#/sequences/{sid}/edit/{draft}/{i}");

    let result = async {
        // ---- draw a box with the mouse on scan 5, away from every box ----
        open_as(&a, &base, &ann, &edit_hash(5)).await;
        let s5 = get(&admin, &scan_url(5)).await;
        let s1 = get(&admin, &scan_url(1)).await;
        let spot = [(-40.0, -40.0), (-40.0, 40.0), (40.0, -40.0), (40.0, 40.0), (-60.0, 0.0), (0.0, -60.0)]
            .into_iter()
            .find(|&(x, y): &(f64, f64)| {
                [&s5, &s1].iter().all(|s| s["boxes"].as_array().unwrap().iter().all(|b| (f(&b["x"]) - x).hypot(f(&b["y"]) - y) > 12.0))
            })
            .expect("a free spot");
        let svg = a.find(By::Id("editor-svg")).await?;
        let rect = svg.rect().await?;
        let origin = (rect.x, rect.y);
        let (sx, sy) = to_screen(spot.0, spot.1, origin);
        let (sx, sy) = (sx.round(), sy.round());
        keys(&a, "d").await;
        let n = saves(&a).await;
        // Drag 30 px to the right (along +y: heading +90 degrees), then 8 px
        // down for the width, click.
        a.action_chain()
            .move_to(sx as i64, sy as i64)
            .click_and_hold()
            .move_by_offset(15, 0)
            .move_by_offset(15, 0)
            .release()
            .move_by_offset(0, 8)
            .click()
            .perform()
            .await?;
        wait_saved(&a, n).await;
        let (x0, y0) = to_metric(sx, sy, origin);
        let (x1, y1) = to_metric(sx + 30.0, sy, origin);
        let s5 = get(&admin, &scan_url(5)).await;
        let drawn = s5["boxes"].as_array().unwrap().iter().find(|b| b["source"] == "manual").expect("the drawn box").clone();
        let box_id = drawn["box_id"].as_str().unwrap().to_string();
        let want_l = (x1 - x0).hypot(y1 - y0);
        assert!((f(&drawn["l"]) - want_l).abs() < 0.05, "{drawn}");
        assert!((f(&drawn["w"]) - 2.0 * 8.0 / SCALE * RES_M).abs() < 0.05, "{drawn}");
        assert!((f(&drawn["yaw"]) - std::f64::consts::FRAC_PI_2).abs() < 1e-3, "{drawn}");
        assert!((f(&drawn["x"]) - x0).abs() < 1e-3 && (f(&drawn["y"]) - (y0 + y1) / 2.0).abs() < 1e-3, "{drawn}");
        assert!(drawn["track_id"].is_string(), "a drawn box starts a track");
        assert!(drawn["t_us"].is_i64(), "the server gave it its azimuth time");

        // ---- move and rotate it with keys (autosaved: one edit, or more
        // when the keys arrive further apart than the autosave's delay) ----
        let n_move = saves(&a).await;
        keys(&a, Key::Up + Key::Up + Key::Up).await;
        keys(&a, Key::Shift + Key::Right).await;
        keys(&a, "ee").await;
        wait_saved(&a, n_move).await;
        let is_moved = |b: &Value| {
            (f(&b["x"]) - (f(&drawn["x"]) + 0.3)).abs() < 1e-3
                && (f(&b["y"]) - (f(&drawn["y"]) + 1.0)).abs() < 1e-3
                && (f(&b["yaw"]) - (f(&drawn["yaw"]) - 2f64.to_radians())).abs() < 1e-3
        };
        let deadline = Instant::now() + Duration::from_secs(30);
        let moved = loop {
            let b = find_box(&get(&admin, &scan_url(5)).await, &box_id).clone();
            if is_moved(&b) && js(&a, "return document.getElementById('save-state').getAttribute('data-state');").await.as_str() == Some("saved") {
                break b;
            }
            assert!(Instant::now() < deadline, "the moved box was never saved: {b}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        let move_edits = saves(&a).await - n_move;
        assert!(move_edits >= 1, "the move was saved");

        // ---- undo and redo (server-side), one step per edit of the move ----
        for _ in 0..move_edits {
            let n = saves(&a).await;
            keys(&a, Key::Control + "z").await;
            wait_saved(&a, n).await;
        }
        let undone = find_box(&get(&admin, &scan_url(5)).await, &box_id).clone();
        assert!((f(&undone["x"]) - f(&drawn["x"])).abs() < 1e-3 && (f(&undone["yaw"]) - f(&drawn["yaw"])).abs() < 1e-3, "{undone}");
        for _ in 0..move_edits {
            let n = saves(&a).await;
            keys(&a, Key::Control + Key::Shift + "z").await;
            wait_saved(&a, n).await;
        }
        let redone = find_box(&get(&admin, &scan_url(5)).await, &box_id).clone();
        assert!((f(&redone["x"]) - f(&moved["x"])).abs() < 1e-3 && (f(&redone["yaw"]) - f(&moved["yaw"])).abs() < 1e-3, "{redone}");

        // ---- keyframes on scans 0 and 4 of the vehicle, interpolate ----
        let sel = format!("polygon.box[data-track-id='{track}']");
        for i in [0, 4] {
            go(&a, &edit_hash(i)).await;
            a.find(By::Css(&sel)).await?.click().await?;
            let n = saves(&a).await;
            keys(&a, "k").await;
            wait_saved(&a, n).await;
        }
        let n = saves(&a).await;
        keys(&a, "i").await;
        wait_saved(&a, n).await;
        let t = get(&admin, &api(&format!("/label-versions/{draft}/tracks/{track}"))).await;
        for i in 1..=3 {
            let bx = t["boxes"].as_array().unwrap().iter().find(|b| b["timestamp_us"] == ts(i)).unwrap_or_else(|| panic!("no box of {track} on scan {i}: {t}"));
            assert_eq!(bx["source"], "interpolated", "{bx}");
        }
        for i in [0, 4] {
            let bx = t["boxes"].as_array().unwrap().iter().find(|b| b["timestamp_us"] == ts(i)).unwrap();
            assert_eq!(bx["keyframe"], true, "{bx}");
        }

        // ---- reload: all there ----
        a.refresh().await?;
        wait_ready(&a, &edit_hash(4)).await;
        go(&a, &edit_hash(2)).await;
        let interp = a.find_all(By::Css(format!("{sel}[data-source='interpolated']"))).await?;
        assert_eq!(interp.len(), 1, "the interpolated box after a reload");
        go(&a, &edit_hash(4)).await;
        assert_eq!(a.find_all(By::Css(format!("{sel}.keyframe"))).await?.len(), 1);
        go(&a, &edit_hash(5)).await;
        let drawn_sel = format!("polygon.box[data-box-id='{box_id}']");
        assert_eq!(a.find_all(By::Css(&drawn_sel)).await?.len(), 1);

        if let Some(dir) = &shots {
            go(&a, &edit_hash(2)).await;
            a.find(By::Css(&sel)).await?.click().await?;
            a.execute("document.getElementById('tone-map').value = 'viridis'; document.getElementById('tone-map').dispatchEvent(new Event('change'));", vec![]).await?;
            keys(&a, "l").await;
            wait_for(&a, "lidar drawn", "return Number(document.getElementById('radar-canvas').getAttribute('data-lidar-points') || 0) > 0;").await;
            wait_for(&a, "trajectory drawn", "return Number(document.querySelector('.trajectory').getAttribute('data-points') || 0) >= 3;").await;
            tokio::time::sleep(Duration::from_millis(500)).await;
            std::fs::create_dir_all(dir).unwrap();
            a.screenshot(&dir.join("editor.png")).await?;
            keys(&a, "l").await;
            go(&a, &edit_hash(5)).await;
        }

        // ---- two sessions edit the same box: the second gets the conflict ----
        open_as(&b, &base, &ann2, &edit_hash(5)).await;
        a.find(By::Css(&drawn_sel)).await?.click().await?;
        let n = saves(&a).await;
        keys(&a, Key::Up).await;
        wait_saved(&a, n).await;
        b.find(By::Css(&drawn_sel)).await?.click().await?;
        keys(&b, Key::Down).await;
        wait_for(&b, "the conflict dialog", "return !document.getElementById('conflict-dialog').classList.contains('hidden');").await;
        let theirs = b.find(By::Id("conflict-theirs")).await?.text().await?;
        assert!(theirs.contains(&box_id), "{theirs}");
        let yours = b.find(By::Id("conflict-yours")).await?.text().await?;
        assert!(yours.contains(&box_id), "{yours}");
        let n = saves(&b).await;
        b.find(By::Id("keep-mine")).await?.click().await?;
        wait_saved(&b, n).await;
        let now = find_box(&get(&admin, &scan_url(5)).await, &box_id).clone();
        assert!((f(&now["x"]) - (f(&redone["x"]) - 0.1)).abs() < 1e-3, "the second edit won: {now} vs {redone}");
        assert!((f(&now["y"]) - f(&redone["y"])).abs() < 1e-3, "{now}");

        // ---- a viewer cannot edit: no PATCH leaves the page ----
        let history = |c: &reqwest::Client| {
            let url = api(&format!("/label-versions/{draft}/history?limit=1"));
            let c = c.clone();
            async move { get(&c, &url).await["total"].as_i64().unwrap() }
        };
        let before = history(&admin).await;
        open_as(&b, &base, &viewer, &edit_hash(5)).await;
        b.execute("window.__writes = 0; const f0 = window.fetch; window.fetch = (u, i) => { if (i && i.method && i.method !== 'GET') window.__writes++; return f0(u, i); };", vec![]).await?;
        assert_eq!(b.find(By::Id("editor")).await?.attr("data-can-edit").await?.as_deref(), Some("false"));
        b.find(By::Css(&drawn_sel)).await?.click().await?;
        keys(&b, Key::Up + "q" + "k" + "t" + Key::Delete).await;
        keys(&b, Key::Control + "z").await;
        keys(&b, "d").await;
        b.action_chain().move_to(sx as i64, sy as i64).click_and_hold().move_by_offset(30, 0).release().move_by_offset(0, 8).click().perform().await?;
        tokio::time::sleep(Duration::from_millis(800)).await; // past the autosave delay
        assert_eq!(js(&b, "return window.__writes;").await.as_i64(), Some(0), "the viewer's page sent a write");
        assert_eq!(history(&admin).await, before, "the draft's history changed");
        assert_eq!(find_box(&get(&admin, &scan_url(5)).await, &box_id), &now);

        // ---- review mode (the admin is a reviewer) ----
        let review_hash = |i: usize| format!("{}?mode=review", edit_hash(i));
        open_as(&a, &base, &server.token, &review_hash(0)).await;
        let n = saves(&a).await;
        keys(&a, "a").await;
        wait_saved(&a, n).await;
        keys(&a, "n").await;
        wait_ready(&a, &review_hash(1)).await;
        let n = saves(&a).await;
        keys(&a, "f").await;
        wait_saved(&a, n).await;
        let rv = get(&admin, &api(&format!("/label-versions/{draft}/reviews"))).await;
        assert_eq!(rv["summary"]["accepted"], 1, "{rv}");
        assert_eq!(rv["summary"]["needs_fix"], 1, "{rv}");
        let states: Vec<(i64, String)> = rv["items"].as_array().unwrap().iter().map(|i| (i["timestamp_us"].as_i64().unwrap(), i["state"].as_str().unwrap().to_string())).collect();
        assert!(states.contains(&(ts(0), "accepted".into())) && states.contains(&(ts(1), "needs_fix".into())), "{states:?}");
        let bar: Value = serde_json::from_str(&a.find(By::Id("review-progress")).await?.attr("data-summary").await?.unwrap()).unwrap();
        assert_eq!(bar, rv["summary"]);
        // A comment on a point: click the image, type, save.
        // (The review panel may move the stage: measure it again.)
        let rect = a.find(By::Id("editor-svg")).await?.rect().await?;
        let origin = (rect.x, rect.y);
        let (cx, cy) = to_screen(spot.0, spot.1, origin);
        a.action_chain().move_to(cx as i64, cy as i64).click().perform().await?;
        a.find(By::Id("comment-text")).await?.send_keys("radar-only car? check").await?;
        a.find(By::Id("comment-save")).await?.click().await?;
        wait_for(&a, "the comment listed", "return document.querySelectorAll('#comment-list li').length === 1;").await;
        let cm = get(&admin, &api(&format!("/label-versions/{draft}/comments?timestamp_us={}", ts(1)))).await;
        assert_eq!(cm["total"], 1, "{cm}");
        let (wx, wy) = to_metric(cx.round(), cy.round(), origin);
        assert!((f(&cm["items"][0]["x"]) - wx).abs() < 0.3 && (f(&cm["items"][0]["y"]) - wy).abs() < 0.3, "{cm}");
        if let Some(dir) = &shots {
            a.find(By::Css(&sel)).await?.click().await.ok();
            tokio::time::sleep(Duration::from_millis(300)).await;
            a.screenshot(&dir.join("review.png")).await?;
        }
        // The shortcut list.
        keys(&a, "?").await;
        let help = a.find(By::Id("shortcuts")).await?;
        assert!(help.is_displayed().await?);
        assert!(help.text().await?.contains("Ctrl+Shift+Z"));
        WebDriverResult::Ok(())
    }
    .await;
    a.quit().await.ok();
    b.quit().await.ok();
    result.expect("browser checks");
}

/// The review queue in review mode: a draft of a version whose moving
/// vehicles the lidar "missed" lists its parent's queue (with no failed
/// request in the console); accepting a radar-only proposal adds the
/// proposed box to the draft; a viewer sees the queue without the accept
/// buttons.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn review_queue_proposals_are_accepted_into_the_draft() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let mut doc: Value = serde_json::from_slice(
        &std::fs::read(seq_dir.join("groundtruth/radar_boxes.json")).unwrap(),
    )
    .unwrap();
    for s in doc["scans"].as_array_mut().unwrap() {
        s["boxes"].as_array_mut().unwrap().retain(|b| {
            f(&b["vx"]).hypot(f(&b["vy"])) < 5.0 || f(&b["x"]).hypot(f(&b["y"])) > 50.0
        });
    }
    let file = env.path().join("missed.json");
    std::fs::write(&file, serde_json::to_vec(&doc).unwrap()).unwrap();
    let sid_s = sid.to_string();
    let v = env.run_json(&[
        "import-labels",
        &sid_s,
        "--file",
        file.to_str().unwrap(),
        "--kind",
        "radar",
    ])["label_version_id"]
        .as_i64()
        .unwrap();
    let out = env.run(&["review-queue", &v.to_string()]);
    assert!(out.status.success(), "{}", common::stderr_of(&out));
    let ann = env.add_user("ann", "annotator");
    let viewer = env.add_user("vic", "viewer");
    let server = env.serve(&[]);
    let c_ann = client_with_token(&ann);
    let r = c_ann
        .post(server.api(&format!("/label-versions/{v}/drafts")))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let draft = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();

    let (_drv, driver_url) = start_chromedriver();
    let (driver, _profile) = session(&driver_url, (1180, 1000)).await;
    let hash = format!("#/sequences/{sid}/edit/{draft}/0?mode=review");
    open_as(&driver, &server.url, &ann, &hash).await;
    wait_for(
        &driver,
        "the parent's queue with accept buttons",
        "return !!document.querySelector('#review-queue button.accept-proposal');",
    )
    .await;
    let heading = js(
        &driver,
        "return document.querySelector('#review-queue h4').textContent;",
    )
    .await;
    assert!(
        heading.as_str().unwrap().contains(&format!("of #{v}")),
        "{heading}"
    );
    // The draft has no queue of its own: the page asked for the parent's
    // directly, so the console shows no failed request (no 409, and no 404
    // for a favicon).
    let errors = console_errors(&driver_url, &driver).await;
    assert!(errors.is_empty(), "browser console errors: {errors:#?}");
    let ts = js(
        &driver,
        "return Number(document.querySelector('#review-queue button.accept-proposal').getAttribute('data-ts'));",
    )
    .await
    .as_i64()
    .unwrap();
    let before_boxes = get(
        &c_ann,
        &server.api(&format!("/label-versions/{draft}/scans/{ts}")),
    )
    .await;
    let n_before = before_boxes["boxes"].as_array().unwrap().len();
    let before = saves(&driver).await;
    js(
        &driver,
        "document.querySelector('#review-queue button.accept-proposal').click(); return true;",
    )
    .await;
    wait_saved(&driver, before).await;
    wait_for(
        &driver,
        "the button says accepted",
        "return [...document.querySelectorAll('#review-queue button.accept-proposal')].some((b) => b.textContent === 'accepted' && b.disabled);",
    )
    .await;
    if let Some(dir) = std::env::var_os("RADLAB_SCREENSHOT_DIR").map(std::path::PathBuf::from) {
        tokio::time::sleep(Duration::from_millis(500)).await;
        std::fs::create_dir_all(&dir).unwrap();
        driver.screenshot(&dir.join("queue.png")).await.unwrap();
    }
    let after = get(
        &c_ann,
        &server.api(&format!("/label-versions/{draft}/scans/{ts}")),
    )
    .await;
    let boxes = after["boxes"].as_array().unwrap();
    assert_eq!(boxes.len(), n_before + 1, "{after}");
    let added = boxes
        .iter()
        .find(|b| b["source"] == "proposal")
        .expect("the proposal's box");
    assert!(
        added["box_id"].is_string() && added["t_us"].is_i64(),
        "{added}"
    );
    // The parent is untouched.
    let parent = get(
        &c_ann,
        &server.api(&format!("/label-versions/{v}/scans/{ts}")),
    )
    .await;
    assert_eq!(parent["boxes"].as_array().unwrap().len(), n_before);

    // Proposals are drawn on the image; a click on one accepts it. Go to
    // the scan of the next proposal not yet accepted.
    let next = js(
        &driver,
        "const b = [...document.querySelectorAll('#review-queue button.accept-proposal')].find((b) => !b.disabled); \
         if (!b) return null; b.closest('li').querySelector('a').click(); \
         return [Number(b.getAttribute('data-ts')), Number(b.getAttribute('data-rank'))];",
    )
    .await;
    let (ts2, rank2) = (next[0].as_i64().unwrap(), next[1].as_i64().unwrap());
    wait_for(
        &driver,
        "the proposal drawn on the image",
        &format!("return !!document.querySelector('#queue-g g[data-rank=\"{rank2}\"] polygon.queue-proposal');"),
    )
    .await;
    let n2 = get(
        &c_ann,
        &server.api(&format!("/label-versions/{draft}/scans/{ts2}")),
    )
    .await["boxes"]
        .as_array()
        .unwrap()
        .len();
    let before = saves(&driver).await;
    js(
        &driver,
        &format!(
            "document.querySelector('#queue-g g[data-rank=\"{rank2}\"] polygon.queue-proposal') \
             .dispatchEvent(new MouseEvent('click', {{bubbles: true}})); return true;"
        ),
    )
    .await;
    wait_saved(&driver, before).await;
    wait_for(
        &driver,
        "the accepted proposal no longer drawn as one",
        &format!("return !document.querySelector('#queue-g g[data-rank=\"{rank2}\"]');"),
    )
    .await;
    let after2 = get(
        &c_ann,
        &server.api(&format!("/label-versions/{draft}/scans/{ts2}")),
    )
    .await;
    assert_eq!(
        after2["boxes"].as_array().unwrap().len(),
        n2 + 1,
        "{after2}"
    );

    // A viewer sees the queue, and no accept button.
    open_as(&driver, &server.url, &viewer, &hash).await;
    wait_for(
        &driver,
        "the queue for the viewer",
        "return !!document.querySelector('#review-queue li');",
    )
    .await;
    let buttons = js(
        &driver,
        "return document.querySelectorAll('#review-queue button.accept-proposal').length;",
    )
    .await;
    assert_eq!(buttons, json!(0));
    driver.quit().await.ok();
}
