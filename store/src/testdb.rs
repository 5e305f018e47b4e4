//! Fresh databases for tests and benchmarks: one new PostgreSQL database
//! per call on the server named by `RADLAB_TEST_PG` (default: the local
//! server, `postgres://postgres@127.0.0.1:5432/postgres`), dropped again by
//! [`drop_postgres_db`]. SQLite needs none of this: a temporary file is a
//! fresh database.

use std::sync::atomic::{AtomicU64, Ordering};

use sqlx::{Connection, Executor, PgConnection};

use crate::{Error, Result};

/// The variable naming the Postgres server (an admin URL whose database
/// may be any existing one) that test databases are created on.
pub const PG_ENV: &str = "RADLAB_TEST_PG";

/// The admin URL of the test Postgres server.
pub fn postgres_admin_url() -> String {
    std::env::var(PG_ENV).unwrap_or_else(|_| "postgres://postgres@127.0.0.1:5432/postgres".into())
}

/// `admin_url` with its database replaced by `db`.
pub fn with_database(admin_url: &str, db: &str) -> String {
    let (base, query) = match admin_url.split_once('?') {
        Some((b, q)) => (b, Some(q)),
        None => (admin_url, None),
    };
    let authority_end = base
        .find("://")
        .map(|i| i + 3)
        .and_then(|start| base[start..].find('/').map(|j| start + j))
        .unwrap_or(base.len());
    let mut url = format!("{}/{db}", &base[..authority_end]);
    if let Some(q) = query {
        url.push('?');
        url.push_str(q);
    }
    url
}

/// Create an empty database with a name no other test uses and return
/// its URL.
pub async fn create_postgres_db(admin_url: &str) -> Result<String> {
    static N: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .subsec_nanos();
    let name = format!(
        "radlab_t_{}_{}_{nanos}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    );
    let mut admin = PgConnection::connect(admin_url).await.map_err(|e| {
        Error::Config(format!(
            "the test PostgreSQL server at {admin_url} (set {PG_ENV}) cannot be reached: {e}"
        ))
    })?;
    admin
        .execute(sqlx::AssertSqlSafe(format!("CREATE DATABASE \"{name}\"")))
        .await?;
    admin.close().await?;
    Ok(with_database(admin_url, &name))
}

/// Drop a database made by [`create_postgres_db`], closing its sessions.
pub async fn drop_postgres_db(admin_url: &str, url: &str) -> Result<()> {
    let name = url
        .split('?')
        .next()
        .and_then(|u| u.rsplit('/').next())
        .unwrap_or_default();
    if !name.starts_with("radlab_t_") {
        return Err(Error::Config(format!(
            "refusing to drop {name:?}: not a test database"
        )));
    }
    let mut admin = PgConnection::connect(admin_url).await?;
    admin
        .execute(sqlx::AssertSqlSafe(format!(
            "DROP DATABASE IF EXISTS \"{name}\" WITH (FORCE)"
        )))
        .await?;
    admin.close().await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::with_database;

    #[test]
    fn the_database_of_a_url_is_replaced() {
        assert_eq!(
            with_database("postgres://postgres@127.0.0.1:5432/postgres", "x"),
            "postgres://postgres@127.0.0.1:5432/x"
        );
        assert_eq!(
            with_database("postgres://u:p@h/db?sslmode=disable", "x"),
            "postgres://u:p@h/x?sslmode=disable"
        );
        assert_eq!(
            with_database("postgres://h:5432", "x"),
            "postgres://h:5432/x"
        );
    }
}
