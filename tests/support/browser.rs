//! Headless Chromium for the browser tests: a chromedriver process (killed
//! on drop) and a session with its own profile. Included with `#[path]` by
//! the tests that drive a browser.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use thirtyfour::prelude::*;

/// A child process killed (and reaped) when dropped.
pub struct Driver(pub Child);

impl Drop for Driver {
    fn drop(&mut self) {
        self.0.kill().ok();
        self.0.wait().ok();
    }
}

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub fn start_chromedriver() -> (Driver, String) {
    let bin = std::env::var("CHROMEDRIVER").unwrap_or_else(|_| "/usr/bin/chromedriver".into());
    assert!(
        std::path::Path::new(&bin).exists(),
        "{bin} not found: the README's test command (scripts/test.sh) installs Debian's chromium and chromium-driver"
    );
    let port = free_port();
    let child = Command::new(&bin)
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start chromedriver");
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            Instant::now() < deadline,
            "chromedriver did not listen on {port}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    (Driver(child), format!("http://127.0.0.1:{port}"))
}

/// A headless Chromium session on `driver_url` (the probe's flags: no
/// background networking on this closed network) with its own profile.
pub async fn session(driver_url: &str, window: (u32, u32)) -> (WebDriver, tempfile::TempDir) {
    let mut caps = DesiredCapabilities::chrome();
    caps.set_binary(&std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into()))
        .unwrap();
    let profile = tempfile::tempdir().unwrap();
    for arg in [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    ] {
        caps.add_arg(arg).unwrap();
    }
    caps.add_arg(&format!("--window-size={},{}", window.0, window.1))
        .unwrap();
    caps.add_arg(&format!("--user-data-dir={}", profile.path().display()))
        .unwrap();
    let driver = WebDriver::new(driver_url, caps)
        .await
        .expect("WebDriver session");
    (driver, profile)
}

/// The browser console's errors since the last call (Chromium's "browser"
/// log, kept by chromedriver from level WARNING by default): script errors,
/// `console.error` and failed loads, e.g. "… favicon.ico - Failed to load
/// resource: the server responded with a status of 404".
pub async fn console_errors(driver_url: &str, driver: &WebDriver) -> Vec<String> {
    let url = format!("{driver_url}/session/{}/se/log", driver.session_id());
    let log: serde_json::Value = reqwest::Client::new()
        .post(url)
        .json(&serde_json::json!({"type": "browser"}))
        .send()
        .await
        .expect("the browser log")
        .json()
        .await
        .expect("the browser log as JSON");
    log["value"]
        .as_array()
        .expect("log entries")
        .iter()
        .filter(|e| e["level"] == "SEVERE")
        .map(|e| e["message"].as_str().unwrap_or_default().to_string())
        .collect()
}
