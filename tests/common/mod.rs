//! Shared helpers of the end-to-end tests: the real `radlab` binary, a
//! simulated drive, the real Boreas files in `tests/data`, and row counts of
//! a database file.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, OnceLock};

use radlab_core::sim::{Scenario, SimConfig, SimSink, simulate};

#[path = "../support/paths.rs"]
pub mod paths;
#[allow(unused_imports)]
pub use paths::{data_file, fixtures, python};

pub fn radlab_bin() -> &'static str {
    env!("CARGO_BIN_EXE_radlab")
}

/// A fresh working directory with its own database and data dir. The
/// database is a new SQLite file, or, when `RADLAB_TEST_DB=postgres`, a new
/// database on the test PostgreSQL server (`RADLAB_TEST_PG`), dropped with
/// the `Env`.
pub struct Env {
    pub dir: tempfile::TempDir,
    admin_token: OnceLock<String>,
    /// The Postgres database of this test: (admin URL, database URL).
    pg: Option<(String, String)>,
}

/// Whether this test run is on PostgreSQL (`RADLAB_TEST_DB=postgres`).
pub fn on_postgres() -> bool {
    std::env::var("RADLAB_TEST_DB").is_ok_and(|v| v == "postgres")
}

fn block_on<F: std::future::Future + Send + 'static>(f: F) -> F::Output
where
    F::Output: Send + 'static,
{
    // On its own thread, so it can be called inside a test's runtime.
    std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime")
            .block_on(f)
    })
    .join()
    .expect("database thread")
}

impl Env {
    pub fn new() -> Env {
        Env::with_postgres(on_postgres())
    }
    /// A fresh `Env` on a new SQLite file (`false`) or a new Postgres
    /// database (`true`), whatever `RADLAB_TEST_DB` says.
    pub fn with_postgres(postgres: bool) -> Env {
        let pg = postgres.then(|| {
            let admin = radlab_store::testdb::postgres_admin_url();
            let a = admin.clone();
            let url = block_on(async move { radlab_store::testdb::create_postgres_db(&a).await })
                .expect("create the test database");
            (admin, url)
        });
        Env {
            dir: tempfile::tempdir().expect("temp dir"),
            admin_token: OnceLock::new(),
            pg,
        }
    }
    /// The database URL every command of this `Env` uses.
    pub fn db_url(&self) -> String {
        match &self.pg {
            Some((_, url)) => url.clone(),
            None => format!("sqlite://{}", self.db_path().display()),
        }
    }
    /// Row counts of every table of this `Env`'s database.
    pub fn db_counts(&self) -> BTreeMap<String, i64> {
        match &self.pg {
            Some(_) => db_counts_url(&self.db_url()),
            None => db_counts(&self.db_path()),
        }
    }
    /// One integer (NULL: -1) from a query on this `Env`'s database, over
    /// the store's own connection (portable SQL: `$N`-free, or one dialect).
    pub fn scalar(&self, sql: &str) -> i64 {
        let url = self.db_url();
        let sql = sql.to_string();
        block_on(async move {
            let pool = radlab_store::connect(&url, 1).await.expect("open db");
            let v: Option<i64> = sqlx::query_scalar(sqlx::AssertSqlSafe(sql.clone()))
                .fetch_one(&pool)
                .await
                .unwrap_or_else(|e| panic!("{sql}: {e}"));
            pool.close().await;
            v.unwrap_or(-1)
        })
    }
    /// The token of this database's admin `admin`, created (through `radlab
    /// user add`) on first use.
    pub fn admin_token(&self) -> String {
        self.admin_token
            .get_or_init(|| self.add_user("admin", "admin"))
            .clone()
    }
    /// `radlab user add NAME --role ROLE`; returns the token.
    pub fn add_user(&self, name: &str, role: &str) -> String {
        let out = self.run(&["user", "add", name, "--role", role]);
        assert!(
            out.status.success(),
            "radlab user add {name} failed: {}",
            stderr_of(&out)
        );
        stdout_json(&out)["token"]
            .as_str()
            .expect("token")
            .to_string()
    }
    pub fn path(&self) -> &Path {
        self.dir.path()
    }
    pub fn db_path(&self) -> PathBuf {
        self.path().join("radlab-data/radlab.db")
    }
    pub fn command(&self) -> Command {
        let mut c = Command::new(radlab_bin());
        c.current_dir(self.path())
            .env("RADLAB_DB", self.db_url())
            .env("RADLAB_DATA_DIR", self.path().join("radlab-data"))
            .env_remove("RADLAB_INGEST_ROOTS")
            .stdin(Stdio::null());
        c
    }
    /// Run `radlab ARGS...` to completion.
    pub fn run(&self, args: &[&str]) -> Output {
        self.command().args(args).output().expect("run radlab")
    }
    /// Start `radlab serve` on a free port; returns the server and its base URL.
    pub fn serve(&self, extra_env: &[(&str, &str)]) -> Server {
        self.serve_workers(1, extra_env)
    }
    /// `radlab serve` with `workers` embedded workers (0: API only).
    pub fn serve_workers(&self, workers: usize, extra_env: &[(&str, &str)]) -> Server {
        let token = self.admin_token();
        let mut c = self.command();
        let workers = workers.to_string();
        c.args(["serve", "--addr", "127.0.0.1:0", "--workers", &workers])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        for (k, v) in extra_env {
            c.env(k, v);
        }
        let mut child = c.spawn().expect("spawn radlab serve");
        let stdout = child.stdout.take().expect("stdout");
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .expect("read serve banner");
        let v: serde_json::Value =
            serde_json::from_str(&line).unwrap_or_else(|e| panic!("serve printed {line:?}: {e}"));
        let url = v["url"]
            .as_str()
            .expect("url")
            .trim_end_matches('/')
            .to_string();
        SERVERS
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((url.clone(), token.clone()));
        Server { child, url, token }
    }
}

impl Drop for Env {
    fn drop(&mut self) {
        if let Some((admin, url)) = self.pg.take() {
            let _ =
                block_on(async move { radlab_store::testdb::drop_postgres_db(&admin, &url).await });
        }
    }
}

/// A running `radlab serve`, killed on drop.
pub struct Server {
    pub child: Child,
    pub url: String,
    /// The admin's token (see [`Env::admin_token`]).
    pub token: String,
}

impl Server {
    pub fn api(&self, path: &str) -> String {
        format!("{}/api/v1{path}", self.url)
    }
    /// An HTTP client that signs every request in as the admin.
    pub fn client(&self) -> reqwest::Client {
        client_with_token(&self.token)
    }
}

/// Base URL and admin token of every server this test process started.
static SERVERS: Mutex<Vec<(String, String)>> = Mutex::new(Vec::new());

/// A client with `Authorization: Bearer <token>` on every request.
pub fn client_with_token(token: &str) -> reqwest::Client {
    let mut h = reqwest::header::HeaderMap::new();
    let mut v = reqwest::header::HeaderValue::from_str(&format!("Bearer {token}"))
        .expect("token is a header value");
    v.set_sensitive(true);
    h.insert(reqwest::header::AUTHORIZATION, v);
    reqwest::Client::builder()
        .default_headers(h)
        .build()
        .expect("reqwest client")
}

/// The admin's client of the server `url` belongs to.
pub fn client_for(url: &str) -> reqwest::Client {
    let servers = SERVERS.lock().unwrap_or_else(|p| p.into_inner());
    let (_, token) = servers
        .iter()
        .rev()
        .find(|(base, _)| url.starts_with(base.as_str()))
        .unwrap_or_else(|| panic!("no server started by this test serves {url}"));
    client_with_token(token)
}

impl Drop for Server {
    fn drop(&mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

struct DirSink(PathBuf);

impl SimSink for DirSink {
    fn write_file(&mut self, rel: &str, bytes: &[u8]) -> radlab_core::Result<()> {
        let p = self.0.join(rel);
        std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
        std::fs::write(p, bytes).expect("write");
        Ok(())
    }
}

/// A short simulated mixed drive (simulated once per test process).
fn cached_sim() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| {
        let tmp = tempfile::tempdir().expect("temp dir");
        let root = tmp.path().join("boreas-sim-test");
        let cfg = SimConfig {
            scenario: Scenario::Mixed,
            seconds: 2.0,
            seed: 11,
            tiny_lidar: true,
            ..SimConfig::default()
        };
        simulate(&cfg, &mut DirSink(root.clone())).expect("simulate");
        (tmp, root)
    })
    .1
}

/// A private copy of the simulated drive at `dst/name`, free to corrupt.
pub fn sim_copy(dst: &Path, name: &str) -> PathBuf {
    let to = dst.join(name);
    copy_dir(cached_sim(), &to);
    to
}

pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read_dir") {
        let e = e.expect("entry");
        let target = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).expect("copy");
        }
    }
}

/// Row counts of every table of the database at `db` (empty map when the
/// file does not exist yet).
pub fn db_counts(db: &Path) -> BTreeMap<String, i64> {
    if !db.exists() {
        return BTreeMap::new();
    }
    db_counts_url(&format!("sqlite://{}", db.display()))
}

/// Row counts of every table of the database at `url` (SQLite or Postgres),
/// as `radlab migrate-db` counts them.
pub fn db_counts_url(url: &str) -> BTreeMap<String, i64> {
    let url = url.to_string();
    block_on(async move {
        let pool = radlab_store::connect(&url, 1).await.expect("open db");
        let counts = radlab_store::migrate_db::row_counts(&pool)
            .await
            .expect("row counts");
        pool.close().await;
        counts
    })
}

pub fn stderr_of(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout_json(o: &Output) -> serde_json::Value {
    let s = String::from_utf8_lossy(&o.stdout);
    serde_json::from_str(s.trim()).unwrap_or_else(|e| {
        panic!(
            "stdout {s:?} is not one JSON object: {e}; stderr: {}",
            stderr_of(o)
        )
    })
}

impl Env {
    /// Run `radlab` with `args` and return its stdout JSON; panics with the
    /// stderr when it fails.
    pub fn run_json(&self, args: &[&str]) -> serde_json::Value {
        let out = self.run(args);
        assert!(
            out.status.success(),
            "radlab {args:?} failed: {}",
            stderr_of(&out)
        );
        stdout_json(&out)
    }

    /// A private copy of the simulated drive, ingested: (directory, sequence id).
    pub fn ingest_sim(&self) -> (PathBuf, i64) {
        let seq = sim_copy(self.path(), "drive");
        let v = self.run_json(&["ingest", seq.to_str().expect("utf-8 path")]);
        (seq, v["sequence_id"].as_i64().expect("sequence_id"))
    }

    /// Import the drive's truth radar boxes (`groundtruth/radar_boxes.json`)
    /// as a `radar` version; returns its id.
    pub fn import_truth(&self, seq_dir: &Path, sid: i64) -> i64 {
        let file = seq_dir.join("groundtruth/radar_boxes.json");
        let v = self.run_json(&[
            "import-labels",
            &sid.to_string(),
            "--file",
            file.to_str().expect("utf-8 path"),
            "--kind",
            "radar",
        ]);
        v["label_version_id"].as_i64().expect("label_version_id")
    }
}
