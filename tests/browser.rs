//! The review UI in a real headless Chromium, driven over WebDriver: open a
//! simulated drive in the viewer (the scan UI's read-only mode), check the
//! boxes drawn against the API, step to the next scan with the arrow key,
//! with no error in the browser console.
//!
//! `RADLAB_SCREENSHOT_DIR=docs/screenshots` writes viewer-signed-in.png
//! there (the README's figure).

use crate::{browser_support, common};

use std::time::{Duration, Instant};

use browser_support::{Driver, console_errors, free_port, session, start_chromedriver};
use common::{Env, sim_copy, stderr_of, stdout_json};
use std::process::Stdio;
use thirtyfour::prelude::*;

async fn wait_ready(driver: &WebDriver, hash: &str) {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let ready = driver
            .execute("return document.body.getAttribute('data-ready');", vec![])
            .await
            .unwrap();
        if ready.json().as_str() == Some(hash) {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "page {hash} never became ready (data-ready = {:?})",
            ready.json()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// A chromedriver process (and its URL) and a headless Chromium session.
async fn browser() -> (Driver, String, WebDriver, tempfile::TempDir) {
    let (process, driver_url) = start_chromedriver();
    let (driver, profile) = session(&driver_url, (1180, 1000)).await;
    (process, driver_url, driver, profile)
}

/// The radar image on the scan UI's canvas: its width in pixels once drawn,
/// 0 when it failed (the reason shown in #editor-error).
async fn image_width(driver: &WebDriver) -> WebDriverResult<i64> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let w = driver
            .execute(
                "const c = document.getElementById('radar-canvas'); \
                 if (!c || !c.hasAttribute('data-loaded')) return -1; \
                 return c.getAttribute('data-loaded') === '1' ? Number(c.getAttribute('data-width-px')) : 0;",
                vec![],
            )
            .await?;
        let w = w.json().as_i64().unwrap_or(-1);
        let err = driver
            .execute(
                "const e = document.getElementById('editor-error'); return e ? e.textContent : '';",
                vec![],
            )
            .await?;
        if w > 0 || (w == 0 && !err.json().as_str().unwrap_or("").is_empty()) {
            return Ok(w);
        }
        assert!(
            Instant::now() < deadline,
            "radar image neither loaded nor failed"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// An attribute of the radar image's canvas.
async fn canvas_attr(driver: &WebDriver, name: &str) -> WebDriverResult<Option<String>> {
    driver.find(By::Id("radar-canvas")).await?.attr(name).await
}

/// Sign in through the page's form with `token` and check who it says.
async fn sign_in(driver: &WebDriver, base: &str, token: &str) -> WebDriverResult<()> {
    driver.goto(format!("{base}/")).await?;
    wait_ready(driver, "sign-in").await;
    // A wrong token is refused on the page, which stays on the form.
    driver
        .find(By::Id("token-input"))
        .await?
        .send_keys(format!("rl_000000000000_{}", "0".repeat(64)))
        .await?;
    driver
        .execute("document.body.removeAttribute('data-ready');", vec![])
        .await?;
    driver.find(By::Id("sign-in-button")).await?.click().await?;
    wait_ready(driver, "sign-in").await;
    let err = driver.find(By::Id("sign-in-error")).await?.text().await?;
    assert!(err.contains("unknown bearer token"), "{err}");
    let input = driver.find(By::Id("token-input")).await?;
    input.send_keys(token).await?;
    driver.find(By::Id("sign-in-button")).await?.click().await?;
    wait_ready(driver, "#/").await;
    let who = driver.find(By::Id("whoami")).await?.text().await?;
    assert_eq!(who, "signed in as admin (admin)");
    Ok(())
}

async fn api_box_count(client: &reqwest::Client, url: &str) -> usize {
    let v: serde_json::Value = client.get(url).send().await.unwrap().json().await.unwrap();
    v["boxes"].as_array().unwrap().len()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn viewer_draws_boxes_and_steps_with_arrow_keys() {
    let env = Env::new();
    let seq = sim_copy(env.path(), "drive");
    let out = env.run(&["ingest", seq.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let sid = stdout_json(&out)["sequence_id"].as_i64().unwrap();
    let server = env.serve(&[]);
    let client = server.client();
    let scans: serde_json::Value = client
        .get(server.api(&format!("/sequences/{sid}/radar-scans?limit=2")))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let (s0, s1) = (
        scans["items"][0]["id"].as_i64().unwrap(),
        scans["items"][1]["id"].as_i64().unwrap(),
    );
    let total = scans["total"].as_i64().unwrap();
    let versions: serde_json::Value = client
        .get(server.api(&format!("/sequences/{sid}/label-versions")))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let version = versions["items"][0]["id"].as_i64().unwrap();
    let want0 = api_box_count(
        &client,
        &server.api(&format!("/radar-scans/{s0}/boxes?version={version}")),
    )
    .await;
    let want1 = api_box_count(
        &client,
        &server.api(&format!("/radar-scans/{s1}/boxes?version={version}")),
    )
    .await;
    assert!(
        want0 > 0 && want1 > 0,
        "the simulated drive should put boxes on the first scans"
    );

    let (_driver_process, driver_url, driver, _profile) = browser().await;
    let shots = std::env::var_os("RADLAB_SCREENSHOT_DIR").map(std::path::PathBuf::from);

    let result = async {
        sign_in(&driver, &server.url, &server.token).await?;
        // The sign-in's wrong token was refused (a 401 in the console):
        // the log from here on.
        console_errors(&driver_url, &driver).await;
        let hash0 = format!("#/sequences/{sid}/scans/0");
        driver.goto(format!("{}/{hash0}", server.url)).await?;
        wait_ready(&driver, &hash0).await;
        // The viewer is the scan UI in its read-only mode.
        let ui = driver.find(By::Id("editor")).await?;
        assert_eq!(ui.attr("data-mode").await?.as_deref(), Some("view"));
        assert_eq!(ui.attr("data-can-edit").await?.as_deref(), Some("false"));
        let polys = driver.find_all(By::Css("#boxes-g polygon.box")).await?;
        assert_eq!(polys.len(), want0, "boxes drawn on scan 0");
        let count = driver
            .find(By::Id("box-count"))
            .await?
            .attr("data-count")
            .await?;
        assert_eq!(count, Some(want0.to_string()));
        let idx = driver.find(By::Id("scan-index")).await?.text().await?;
        assert_eq!(idx, format!("1 of {total}"));
        let t0 = driver
            .find(By::Id("scan-time"))
            .await?
            .attr("data-timestamp-us")
            .await?
            .unwrap();
        assert_eq!(t0, scans["items"][0]["timestamp_us"].to_string());
        // The radar image really loaded, and is tone-mapped: a gain above
        // 1 chosen from the image (a linear scan shown as is is dark).
        assert_eq!(image_width(&driver).await?, 640);
        let gain = driver
            .find(By::Id("tone-gain"))
            .await?
            .prop("value")
            .await?
            .unwrap();
        assert!(gain.parse::<f64>().unwrap() > 1.0, "tone gain {gain}");
        let links = driver
            .find(By::Id("open-editor"))
            .await?
            .attr("href")
            .await?
            .unwrap();
        assert_eq!(links, format!("#/sequences/{sid}/edit/{version}/0"));

        driver
            .find(By::Tag("body"))
            .await?
            .send_keys(Key::Right)
            .await?;
        let hash1 = format!("#/sequences/{sid}/scans/1");
        wait_ready(&driver, &hash1).await;
        let idx = driver.find(By::Id("scan-index")).await?.text().await?;
        assert_eq!(idx, format!("2 of {total}"));
        let polys = driver.find_all(By::Css("#boxes-g polygon.box")).await?;
        assert_eq!(polys.len(), want1, "boxes drawn on scan 1");
        let t1 = driver
            .find(By::Id("scan-time"))
            .await?
            .attr("data-timestamp-us")
            .await?
            .unwrap();
        assert_eq!(t1, scans["items"][1]["timestamp_us"].to_string());
        assert_eq!(image_width(&driver).await?, 640);
        let review = driver
            .find(By::Id("open-review"))
            .await?
            .attr("href")
            .await?
            .unwrap();
        assert_eq!(
            review,
            format!("#/sequences/{sid}/edit/{version}/1?mode=review")
        );

        driver
            .find(By::Tag("body"))
            .await?
            .send_keys(Key::Left)
            .await?;
        wait_ready(&driver, &hash0).await;
        assert_eq!(
            driver.find(By::Id("scan-index")).await?.text().await?,
            format!("1 of {total}")
        );
        if let Some(dir) = &shots {
            tokio::time::sleep(Duration::from_millis(300)).await;
            std::fs::create_dir_all(dir).unwrap();
            driver.screenshot(&dir.join("viewer-signed-in.png")).await?;
        }
        // Stepping, the images, the boxes: no error in the console (no
        // failed request, no missing favicon).
        let errors = console_errors(&driver_url, &driver).await;
        assert!(errors.is_empty(), "browser console errors: {errors:#?}");

        // The viewer's "edit this version" opens the editor of the (here
        // published, so read-only) radar version at the scan shown: the
        // simulator's radar truth, imported now.
        let truth = seq.join("groundtruth/radar_boxes.json");
        let o = env.run(&[
            "import-labels",
            &sid.to_string(),
            "--file",
            truth.to_str().unwrap(),
            "--kind",
            "radar",
        ]);
        assert!(o.status.success(), "{}", stderr_of(&o));
        let radar = stdout_json(&o)["label_version_id"].as_i64().unwrap();
        let want_radar = api_box_count(
            &client,
            &server.api(&format!("/radar-scans/{s0}/boxes?version={radar}")),
        )
        .await;
        assert!(want_radar > 0, "the truth puts boxes on the first scan");
        let view_radar = format!("#/sequences/{sid}/scans/0?version={radar}");
        driver
            .execute(&format!("location.hash = '{view_radar}';"), vec![])
            .await?;
        wait_ready(&driver, &view_radar).await;
        driver.find(By::Id("open-editor")).await?.click().await?;
        let edit0 = format!("#/sequences/{sid}/edit/{radar}/0");
        wait_ready(&driver, &edit0).await;
        let ui = driver.find(By::Id("editor")).await?;
        assert_eq!(ui.attr("data-mode").await?.as_deref(), Some("edit"));
        assert_eq!(
            driver
                .find_all(By::Css("#boxes-g polygon.box"))
                .await?
                .len(),
            want_radar
        );
        assert_eq!(image_width(&driver).await?, 640);
        let note = driver.find(By::Id("read-only-note")).await?.text().await?;
        assert!(note.contains("published"), "{note}");
        if let Some(dir) = &shots {
            tokio::time::sleep(Duration::from_millis(300)).await;
            driver.screenshot(&dir.join("editor-readonly.png")).await?;
        }
        WebDriverResult::Ok(())
    }
    .await;
    driver.quit().await.ok();
    result.expect("browser checks");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluation_page_shows_metrics_and_speed_bin_chart() {
    let env = Env::new();
    let seq = sim_copy(env.path(), "drive");
    let out = env.run(&["ingest", seq.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let sid = stdout_json(&out)["sequence_id"]
        .as_i64()
        .unwrap()
        .to_string();
    let truth = seq.join("groundtruth/radar_boxes.json");
    let o = env.run(&[
        "import-labels",
        &sid,
        "--file",
        truth.to_str().unwrap(),
        "--kind",
        "radar",
    ]);
    assert!(o.status.success(), "{}", stderr_of(&o));
    let v = stdout_json(&o)["label_version_id"].as_i64().unwrap();
    let server = env.serve(&[]);
    let client = server.client();
    let r: serde_json::Value = client
        .post(server.api("/evaluations"))
        .json(&serde_json::json!({"reference_version": v, "predictions_version": v}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let id = r["id"].as_i64().unwrap();
    let start = Instant::now();
    let metrics = loop {
        let e: serde_json::Value = client
            .get(server.api(&format!("/evaluations/{id}")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if e["status"] == "succeeded" {
            break e["metrics"].clone();
        }
        assert!(start.elapsed() < Duration::from_secs(60), "{e}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let bins_with_frames = metrics["speed_bins"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|b| b["frames"].as_i64().unwrap_or(0) > 0)
        .count();
    assert!(bins_with_frames > 0);

    let (_p, _driver_url, driver, _profile) = browser().await;
    let result = async {
        sign_in(&driver, &server.url, &server.token).await?;
        let hash = format!("#/evaluations/{id}");
        driver.goto(format!("{}/{hash}", server.url)).await?;
        wait_ready(&driver, &hash).await;
        let mota = driver
            .find(By::Css("td[data-metric='MOTA']"))
            .await?
            .text()
            .await?;
        assert_eq!(mota, "100.00%");
        let bars = driver
            .find_all(By::Css("svg[data-chart='mota-idf1'] rect.bar"))
            .await?;
        assert_eq!(
            bars.len(),
            2 * bins_with_frames,
            "one MOTA and one IDF1 bar per speed bin with frames"
        );
        let first = bars[0].attr("data-value").await?.unwrap();
        assert!((first.parse::<f64>().unwrap() - 1.0).abs() < 1e-9);
        WebDriverResult::Ok(())
    }
    .await;
    driver.quit().await.ok();
    result.expect("browser checks");
}

/// The image switch: raw, estimated (Doppler ego velocity) and ground truth
/// (GNSS-INS). Before the ego-doppler job ran, "estimated" shows the API's
/// message; after `radlab ego-velocity`, it loads; the choice survives the
/// arrow keys; boxes carry their Doppler estimate.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn viewer_switches_between_raw_and_undistorted_images() {
    let env = Env::new();
    let seq = sim_copy(env.path(), "drive");
    let out = env.run(&["ingest", seq.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let sid = stdout_json(&out)["sequence_id"].as_i64().unwrap();
    let server = env.serve(&[]);
    let (_p, _driver_url, driver, _profile) = browser().await;

    async fn choose_undistort(driver: &WebDriver, value: &str) -> WebDriverResult<()> {
        driver
            .execute(
                "const s = document.getElementById('undistort-select'); s.value = arguments[0]; s.dispatchEvent(new Event('change'));",
                vec![serde_json::json!(value)],
            )
            .await?;
        Ok(())
    }

    let result = async {
        sign_in(&driver, &server.url, &server.token).await?;
        let hash = format!("#/sequences/{sid}/scans/0?undistort=estimated");
        driver.goto(format!("{}/{hash}", server.url)).await?;
        wait_ready(&driver, &hash).await;
        assert_eq!(
            image_width(&driver).await?,
            0,
            "no estimate yet: the image fails"
        );
        let msg = driver.find(By::Id("editor-error")).await?.text().await?;
        assert!(msg.contains("ego-doppler"), "{msg}");

        // Estimate (the CLI, against the same database), then reload.
        let out = env.run(&["ego-velocity", &sid.to_string()]);
        assert!(out.status.success(), "{}", stderr_of(&out));
        driver.refresh().await?;
        wait_ready(&driver, &hash).await;
        assert_eq!(image_width(&driver).await?, 640);
        let sel = driver.find(By::Id("undistort-select")).await?;
        assert_eq!(sel.prop("value").await?.as_deref(), Some("estimated"));

        // Switch to ground truth with the select, then step with →.
        choose_undistort(&driver, "groundtruth").await?;
        // The select keeps the label version shown (the newest: 1, labels_detection).
        let hash_gt = format!("#/sequences/{sid}/scans/0?version=1&undistort=groundtruth");
        wait_ready(&driver, &hash_gt).await;
        assert_eq!(image_width(&driver).await?, 640);
        assert_eq!(
            canvas_attr(&driver, "data-undistort").await?.as_deref(),
            Some("groundtruth")
        );
        driver
            .find(By::Tag("body"))
            .await?
            .send_keys(Key::Right)
            .await?;
        let hash1 = format!("#/sequences/{sid}/scans/1?version=1&undistort=groundtruth");
        wait_ready(&driver, &hash1).await;
        assert_eq!(image_width(&driver).await?, 640);
        assert_eq!(
            canvas_attr(&driver, "data-undistort").await?.as_deref(),
            Some("groundtruth")
        );
        assert!(
            canvas_attr(&driver, "data-src")
                .await?
                .unwrap()
                .contains("undistort=groundtruth")
        );

        // Back to raw.
        choose_undistort(&driver, "none").await?;
        let hash_raw = format!("#/sequences/{sid}/scans/1?version=1");
        wait_ready(&driver, &hash_raw).await;
        assert_eq!(image_width(&driver).await?, 640);
        WebDriverResult::Ok(())
    }
    .await;
    driver.quit().await.ok();
    result.expect("browser checks");
}

/// `radlab demo` prints a sign-in link with the token in the URL fragment:
/// opening it signs the browser in (and the token leaves the address bar);
/// signing out returns to the form.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demo_sign_in_link_opens_signed_in() {
    use std::io::{BufRead, BufReader};
    let env = Env::new();
    let port = free_port();
    let mut child = env
        .command()
        .args([
            "demo",
            "--addr",
            &format!("127.0.0.1:{port}"),
            "--seconds",
            "2",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn radlab demo");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if let Some(i) = line.find("http://")
                && line.contains("#token=")
            {
                tx.send(line[i..].trim().to_string()).ok();
            }
        }
    });
    let mut banner = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut banner)
        .expect("serve banner");
    let _server = Driver(child);
    let link = rx
        .recv_timeout(Duration::from_secs(5))
        .expect("demo printed a sign-in link");
    assert!(
        link.starts_with(&format!("http://127.0.0.1:{port}/#token=rl_")),
        "{link}"
    );
    let (_p, _driver_url, driver, _profile) = browser().await;
    let result = async {
        driver.goto(link.clone()).await?;
        wait_ready(&driver, "#/").await;
        let who = driver.find(By::Id("whoami")).await?;
        assert_eq!(who.attr("data-user").await?.as_deref(), Some("demo"));
        assert_eq!(who.text().await?, "signed in as demo (admin)");
        let url = driver.current_url().await?;
        assert!(!url.as_str().contains("token"), "{url}");
        assert_eq!(
            driver.find_all(By::Css("#sequences tbody tr")).await?.len(),
            1
        );
        driver.find(By::Id("sign-out")).await?.click().await?;
        wait_ready(&driver, "sign-in").await;
        assert!(driver.find_all(By::Id("whoami")).await?.is_empty());
        WebDriverResult::Ok(())
    }
    .await;
    driver.quit().await.ok();
    result.expect("browser checks");
}
