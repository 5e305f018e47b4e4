//! radlab-store: the database (sqlx on SQLite, STRICT tables, WAL; or on
//! PostgreSQL) and the
//! blob store (object_store, local filesystem by default).
//!
//! - [`Store`]: a pool plus a blob store; [`Store::open`] connects to
//!   SQLite (creating the file) or PostgreSQL through sqlx's `Any` driver
//!   and runs the embedded migrations of that backend (`migrations/sqlite`
//!   or `migrations/postgres`).
//! - [`sequences`]: sequences, files, poses, radar scans, lidar frames,
//!   detection sets.
//! - [`ego`]: radar ego velocities estimated from Doppler, per scan.
//! - [`labels`]: immutable label versions and their boxes.
//! - [`jobs`]: the durable job queue (dependencies, leases, retries).
//! - [`runs`]: label runs, a sequence's stage DAG enqueued as jobs.
//! - [`schedules`]: cron / new-detections schedules and their fires.
//! - [`users`]: users, roles, API tokens (SHA-256, constant-time check)
//!   and the author of writes.
//! - [`files`]: reading a stored file back with its size and hash checked.
//!
//! Functions that write take a `&mut DbConn`, so a caller can run
//! several of them in one transaction (ingest is all-or-nothing).

pub mod bag;
pub mod blobs;
pub mod datasets;
pub mod ego;
pub mod error;
pub mod evaluations;
pub mod files;
pub mod jobs;
pub mod labels;
pub mod migrate_db;
pub mod queue;
pub mod review;
pub mod runs;
pub mod schedules;
pub mod sequences;
#[cfg(feature = "testdb")]
pub mod testdb;
pub mod users;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Once};
use std::time::Duration;

use object_store::ObjectStore;
use sqlx::any::AnyPoolOptions;
pub use sqlx::{AnyConnection as DbConn, AnyPool as DbPool};
/// A connection taken from the pool (derefs to [`DbConn`]).
pub type PoolConn = sqlx::pool::PoolConnection<sqlx::Any>;
/// A transaction of the pool (derefs to [`DbConn`]).
pub type Tx = sqlx::Transaction<'static, sqlx::Any>;

pub use error::{Error, Result, Unavailable};

/// The embedded migrations, SQLite dialect.
pub static MIGRATOR_SQLITE: sqlx::migrate::Migrator = sqlx::migrate!("../migrations/sqlite");
/// The embedded migrations, PostgreSQL dialect: the same versions,
/// describing the same schema (`tests/schema_backends.rs` compares them).
pub static MIGRATOR_POSTGRES: sqlx::migrate::Migrator = sqlx::migrate!("../migrations/postgres");

/// The version string recorded with every label version.
pub const CODE_VERSION: &str = concat!("radlab ", env!("CARGO_PKG_VERSION"));

/// Which database a URL, pool or connection talks to. Most SQL is
/// portable (`$N` placeholders, `RETURNING`, `ON CONFLICT`); the few
/// statements that are not branch on this.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

impl Backend {
    /// `sqlite:` / `sqlite://` or `postgres://` / `postgresql://`.
    pub fn of_url(url: &str) -> Result<Backend> {
        if url.starts_with("sqlite:") {
            Ok(Backend::Sqlite)
        } else if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            Ok(Backend::Postgres)
        } else {
            Err(Error::Config(format!(
                "RADLAB_DB: the database URL must start with sqlite:// or postgres://, not {:?}",
                url.split("://").next().unwrap_or(url)
            )))
        }
    }

    pub fn of_pool(pool: &DbPool) -> Backend {
        match pool.connect_options().database_url.scheme() {
            "postgres" | "postgresql" => Backend::Postgres,
            _ => Backend::Sqlite,
        }
    }

    pub fn of_conn(conn: &DbConn) -> Backend {
        if conn.backend_name() == "PostgreSQL" {
            Backend::Postgres
        } else {
            Backend::Sqlite
        }
    }

    pub fn migrator(self) -> &'static sqlx::migrate::Migrator {
        match self {
            Backend::Sqlite => &MIGRATOR_SQLITE,
            Backend::Postgres => &MIGRATOR_POSTGRES,
        }
    }

    /// The statement that opens a write transaction: SQLite takes the
    /// write lock at once (`BEGIN IMMEDIATE`, so a read-then-write cannot
    /// deadlock on the upgrade); Postgres locks rows as it writes.
    pub fn begin_write_sql(self) -> &'static str {
        match self {
            Backend::Sqlite => "BEGIN IMMEDIATE",
            Backend::Postgres => "BEGIN",
        }
    }
}

/// Open a pool on `db_url` without migrating. SQLite files (and their
/// folders) are created when missing and run in WAL mode with foreign keys
/// and a 30 s busy timeout.
pub async fn connect(db_url: &str, max_connections: u32) -> Result<DbPool> {
    static DRIVERS: Once = Once::new();
    DRIVERS.call_once(sqlx::any::install_default_drivers);
    let backend = Backend::of_url(db_url)?;
    let mut url = db_url.to_string();
    if backend == Backend::Sqlite {
        let path = db_url
            .strip_prefix("sqlite://")
            .or_else(|| db_url.strip_prefix("sqlite:"))
            .unwrap_or(db_url);
        let path = path.split('?').next().unwrap_or(path);
        if let Some(parent) = Path::new(path).parent()
            && !parent.as_os_str().is_empty()
        {
            std::fs::create_dir_all(parent)
                .map_err(|e| Error::io(parent.display().to_string(), e))?;
        }
        if !url.contains("mode=") && !path.contains(":memory:") {
            url.push_str(if url.contains('?') {
                "&mode=rwc"
            } else {
                "?mode=rwc"
            });
        }
    }
    let pool = AnyPoolOptions::new()
        .max_connections(max_connections)
        .after_connect(move |conn, _meta| {
            Box::pin(async move {
                if backend == Backend::Sqlite {
                    use sqlx::Executor;
                    conn.execute(sqlx::AssertSqlSafe(format!(
                        "PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL; \
                         PRAGMA foreign_keys = ON; PRAGMA busy_timeout = {}; \
                         PRAGMA cache_size = -{}",
                        busy_timeout().as_millis(),
                        sqlite_cache_kib()
                    )))
                    .await?;
                }
                Ok(())
            })
        })
        .connect(&url)
        .await?;
    Ok(pool)
}

/// The database pool and the blob store.
#[derive(Clone, Debug)]
pub struct Store {
    pub pool: DbPool,
    pub blobs: Arc<dyn ObjectStore>,
    /// The blobs are in a shared object store (`RADLAB_BLOBS=s3://...`), not
    /// only on this host: built dataset exports are put there too.
    pub blobs_shared: bool,
    pub data_dir: PathBuf,
}

impl Store {
    /// Open (creating if needed) the database at `db_url` (for example
    /// `sqlite://radlab-data/radlab.db` or `postgres://127.0.0.1/radlab`)
    /// with the blob store under `data_dir/blobs`, and bring the schema up
    /// to date.
    pub async fn open(db_url: &str, data_dir: &Path) -> Result<Store> {
        Store::open_with(db_url, data_dir, None).await
    }

    /// [`Store::open`] with the blobs in the object store `blobs_url`
    /// (`s3://bucket/prefix`; see [`blob_store`]) instead of
    /// `data_dir/blobs`.
    pub async fn open_with(
        db_url: &str,
        data_dir: &Path,
        blobs_url: Option<&str>,
    ) -> Result<Store> {
        std::fs::create_dir_all(data_dir)
            .map_err(|e| Error::io(data_dir.display().to_string(), e))?;
        let blobs = blob_store(data_dir, blobs_url)?;
        let pool = connect(db_url, 8).await?;
        Backend::of_pool(&pool).migrator().run(&pool).await?;
        Ok(Store {
            pool,
            blobs,
            blobs_shared: blobs_url.is_some_and(|u| u.starts_with("s3://")),
            data_dir: data_dir.to_path_buf(),
        })
    }
}

/// The blob store: `data_dir/blobs` on the local filesystem (the default,
/// or `file:///path` elsewhere), or with `blobs_url = s3://bucket/prefix`
/// an S3-compatible object store (object
/// store's AWS builder: region, endpoint and credentials from the usual
/// `AWS_*` variables, e.g. `AWS_ENDPOINT`, `AWS_ACCESS_KEY_ID`,
/// `AWS_SECRET_ACCESS_KEY`, `AWS_REGION`, `AWS_ALLOW_HTTP=true` for a
/// plain-HTTP endpoint).
pub fn blob_store(data_dir: &Path, blobs_url: Option<&str>) -> Result<Arc<dyn ObjectStore>> {
    match blobs_url.filter(|u| !u.is_empty()) {
        None => {
            let blob_dir = data_dir.join("blobs");
            std::fs::create_dir_all(&blob_dir)
                .map_err(|e| Error::io(blob_dir.display().to_string(), e))?;
            Ok(Arc::new(
                object_store::local::LocalFileSystem::new_with_prefix(&blob_dir)?,
            ))
        }
        Some(url) if url.starts_with("file://") => {
            let dir = Path::new(&url["file://".len()..]);
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir.display().to_string(), e))?;
            Ok(Arc::new(
                object_store::local::LocalFileSystem::new_with_prefix(dir)?,
            ))
        }
        Some(url) => {
            let Some(rest) = url.strip_prefix("s3://") else {
                return Err(Error::Config(format!(
                    "RADLAB_BLOBS: {url:?} is neither s3://bucket/prefix nor file:///path"
                )));
            };
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            if bucket.is_empty() {
                return Err(Error::Config(format!(
                    "RADLAB_BLOBS: {url:?} names no bucket"
                )));
            }
            let s3 = object_store::aws::AmazonS3Builder::from_env()
                .with_bucket_name(bucket)
                .build()?;
            let prefix = prefix.trim_matches('/');
            Ok(if prefix.is_empty() {
                Arc::new(s3)
            } else {
                Arc::new(object_store::prefix::PrefixStore::new(s3, prefix))
            })
        }
    }
}

/// The most page cache one SQLite connection keeps, MiB, unless
/// `RADLAB_SQLITE_CACHE_MB` says otherwise. SQLite's default is 2 MiB: a
/// large import's inserts into the box table and its track index then
/// spill pages to the WAL and read them back many times over.
pub const SQLITE_CACHE_MB: u64 = 32;

/// The page cache per SQLite connection, KiB (`PRAGMA cache_size = -KiB`):
/// `RADLAB_SQLITE_CACHE_MB` when set (a whole number of MiB, at least 1),
/// else [`SQLITE_CACHE_MB`]. Pages are allocated as they are used.
pub fn sqlite_cache_kib() -> u64 {
    std::env::var("RADLAB_SQLITE_CACHE_MB")
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .unwrap_or(SQLITE_CACHE_MB)
        .clamp(1, 1 << 20)
        * 1024
}

/// How long a connection waits for another writer's lock.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(30);

/// The SQLite busy timeout in use: `RADLAB_BUSY_TIMEOUT_MS` when set (a
/// whole number of milliseconds), else [`BUSY_TIMEOUT`]. A write that waits
/// longer for another writer fails as [`error::Unavailable::Busy`].
pub fn busy_timeout() -> Duration {
    std::env::var("RADLAB_BUSY_TIMEOUT_MS")
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .map_or(BUSY_TIMEOUT, Duration::from_millis)
}

impl Store {
    /// Whether the database takes a write now, waiting at most `wait` for
    /// another writer; nothing is written. SQLite: the write lock (`BEGIN
    /// IMMEDIATE`) is taken and released. Postgres: the server is not a
    /// read-only standby and the session is not read-only. `false` when
    /// read-only, or locked for longer than `wait`.
    pub async fn writable(&self, wait: Duration) -> Result<bool> {
        use sqlx::Connection;
        let mut conn = self.pool.acquire().await?;
        match Backend::of_pool(&self.pool) {
            Backend::Sqlite => {
                let set_wait = |d: Duration| {
                    sqlx::query(sqlx::AssertSqlSafe(format!(
                        "PRAGMA busy_timeout = {}",
                        d.as_millis()
                    )))
                };
                set_wait(wait).execute(&mut *conn).await?;
                let ok = match conn.begin_with("BEGIN IMMEDIATE").await {
                    Ok(tx) => tx.rollback().await.is_ok(),
                    Err(_) => false,
                };
                set_wait(busy_timeout()).execute(&mut *conn).await?;
                Ok(ok)
            }
            Backend::Postgres => {
                let read_only: String = sqlx::query_scalar(
                    "SELECT CASE WHEN pg_is_in_recovery() OR current_setting('transaction_read_only') = 'on' \
                     THEN 'yes' ELSE 'no' END",
                )
                .fetch_one(&mut *conn)
                .await?;
                Ok(read_only == "no")
            }
        }
    }

    /// A round trip to the database.
    pub async fn ping(&self) -> Result<()> {
        let _: i64 = sqlx::query_scalar("SELECT 1").fetch_one(&self.pool).await?;
        Ok(())
    }
}

/// `VALUES (.., ..), (.., ..), ..` for a multi-row INSERT of `rows` rows of
/// `width` columns. Postgres: `$1, .., $width, $width+1, ..` (sqlx's
/// `QueryBuilder` writes `?`, which Postgres refuses). SQLite: anonymous
/// `?`, bound by position: sqlx finds each numbered `$N` of a statement
/// through `sqlite3_bind_parameter_name`, a linear search, so a statement
/// of thousands of `$N` binds in quadratic time (a 345,000-box label import
/// over HTTP hit the 120 s request timeout; with `?` it takes 5.4 s).
pub(crate) fn values_placeholders(backend: Backend, rows: usize, width: usize) -> String {
    let mut sql = String::with_capacity(rows * width * 5 + 8);
    sql.push_str("VALUES ");
    let mut k = 0;
    for r in 0..rows {
        sql.push_str(if r == 0 { "(" } else { ", (" });
        for c in 0..width {
            k += 1;
            if c > 0 {
                sql.push_str(", ");
            }
            match backend {
                Backend::Postgres => {
                    sql.push('$');
                    sql.push_str(&k.to_string());
                }
                Backend::Sqlite => sql.push('?'),
            }
        }
        sql.push(')');
    }
    sql
}

/// Microseconds since the Unix epoch, now.
pub fn now_us() -> i64 {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    d.as_micros() as i64
}

#[cfg(test)]
mod placeholder_tests {
    use super::{Backend, values_placeholders};

    #[test]
    fn multi_row_placeholders_are_positional_on_sqlite_and_numbered_on_postgres() {
        assert_eq!(
            values_placeholders(Backend::Sqlite, 2, 3),
            "VALUES (?, ?, ?), (?, ?, ?)"
        );
        assert_eq!(
            values_placeholders(Backend::Postgres, 2, 3),
            "VALUES ($1, $2, $3), ($4, $5, $6)"
        );
        // A full import chunk on SQLite names no parameter.
        assert!(!values_placeholders(Backend::Sqlite, 512, 23).contains('$'));
    }
}
