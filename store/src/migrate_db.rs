//! Moving a deployment between databases (`radlab migrate-db`): every row
//! of every table, in one transaction on the destination, which must be
//! empty. Values keep their ids, so references, label versions and edits
//! survive as they were; the destination's own identity sequences are moved
//! past the copied ids.
//!
//! The copy must not run the destination's triggers (they derive rows and
//! authors at insert time; the source already holds what they derived) nor
//! check references row by row (a draft edit names the later edit that
//! undid it): Postgres runs the transaction with
//! `session_replication_role = replica` (a superuser setting), SQLite drops
//! its triggers inside the transaction and recreates them from their stored
//! SQL before committing, with foreign keys checked at commit
//! (`defer_foreign_keys`).

use std::collections::BTreeMap;

use futures::TryStreamExt;
use sqlx::Row;

use crate::{Backend, DbConn, DbPool, Error, Result};

/// The value class of a column, as both schemas declare it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ValueClass {
    Integer,
    Float,
    Text,
    Bytes,
}

/// Tables (without sqlx's bookkeeping) and their columns in order.
async fn columns(pool: &DbPool) -> Result<BTreeMap<String, Vec<(String, ValueClass)>>> {
    let mut out: BTreeMap<String, Vec<(String, ValueClass)>> = BTreeMap::new();
    match Backend::of_pool(pool) {
        Backend::Sqlite => {
            let rows: Vec<(String, String, String)> = sqlx::query_as(
                "SELECT m.name, p.name, p.type FROM sqlite_master m, pragma_table_info(m.name) p \
                 WHERE m.type = 'table' AND m.name NOT LIKE 'sqlite_%' AND m.name NOT LIKE '_sqlx%' \
                 ORDER BY m.name, p.cid",
            )
            .fetch_all(pool)
            .await?;
            for (t, c, ty) in rows {
                let class = match ty.as_str() {
                    "INTEGER" => ValueClass::Integer,
                    "REAL" => ValueClass::Float,
                    "TEXT" => ValueClass::Text,
                    "BLOB" => ValueClass::Bytes,
                    other => {
                        return Err(Error::Config(format!("column {t}.{c} has type {other:?}")));
                    }
                };
                out.entry(t).or_default().push((c, class));
            }
        }
        Backend::Postgres => {
            let rows: Vec<(String, String, String)> = sqlx::query_as(
                "SELECT table_name::text, column_name::text, data_type::text FROM information_schema.columns \
                 WHERE table_schema = current_schema() AND table_name NOT LIKE '_sqlx%' \
                 ORDER BY table_name, ordinal_position",
            )
            .fetch_all(pool)
            .await?;
            for (t, c, ty) in rows {
                let class = match ty.as_str() {
                    "bigint" => ValueClass::Integer,
                    "double precision" => ValueClass::Float,
                    "text" => ValueClass::Text,
                    "bytea" => ValueClass::Bytes,
                    other => {
                        return Err(Error::Config(format!("column {t}.{c} has type {other:?}")));
                    }
                };
                out.entry(t).or_default().push((c, class));
            }
        }
    }
    Ok(out)
}

/// The applied migration versions.
async fn versions(pool: &DbPool) -> Result<Vec<i64>> {
    Ok(sqlx::query_scalar(
        "SELECT version FROM _sqlx_migrations WHERE success = TRUE ORDER BY version",
    )
    .fetch_all(pool)
    .await?)
}

/// Row counts of every table.
pub async fn row_counts(pool: &DbPool) -> Result<BTreeMap<String, i64>> {
    let mut out = BTreeMap::new();
    for t in columns(pool).await?.keys() {
        let n: i64 =
            sqlx::query_scalar(sqlx::AssertSqlSafe(format!("SELECT COUNT(*) FROM \"{t}\"")))
                .fetch_one(pool)
                .await?;
        out.insert(t.clone(), n);
    }
    Ok(out)
}

/// What [`migrate`] copied: rows per table.
#[derive(Debug, serde::Serialize)]
pub struct Migrated {
    pub tables: BTreeMap<String, i64>,
    pub rows: i64,
}

/// Rows per multi-row INSERT (well under both backends' parameter limits).
const MAX_PARAMS: usize = 30_000;

/// Copy every row of `from` into `to`. Both must be migrated to the same
/// versions; `to` must hold no rows. All or nothing: on any error the
/// destination is left as it was.
pub async fn migrate(from: &DbPool, to: &DbPool) -> Result<Migrated> {
    let (vf, vt) = (versions(from).await?, versions(to).await?);
    if vf != vt {
        return Err(Error::Conflict(format!(
            "the databases are at different schema versions (source {:?}, destination {:?}); \
             open both with this radlab first",
            vf.last(),
            vt.last()
        )));
    }
    let tables = columns(from).await?;
    let dest_tables = columns(to).await?;
    if tables.keys().ne(dest_tables.keys()) {
        return Err(Error::Conflict(
            "the two schemas have different tables".into(),
        ));
    }
    for (t, n) in row_counts(to).await? {
        if n > 0 {
            return Err(Error::Conflict(format!(
                "the destination is not empty: table {t} has {n} rows; migrate into a new database"
            )));
        }
    }
    let dest = Backend::of_pool(to);
    let mut tx = to.begin().await?;
    let mut triggers: Vec<String> = Vec::new();
    match dest {
        Backend::Postgres => {
            sqlx::query("SET LOCAL session_replication_role = replica")
                .execute(&mut *tx)
                .await?;
        }
        Backend::Sqlite => {
            sqlx::query("PRAGMA defer_foreign_keys = ON")
                .execute(&mut *tx)
                .await?;
            let stored: Vec<(String, String)> = sqlx::query_as(
                "SELECT name, sql FROM sqlite_master WHERE type = 'trigger' ORDER BY name",
            )
            .fetch_all(&mut *tx)
            .await?;
            for (name, sql) in stored {
                sqlx::query(sqlx::AssertSqlSafe(format!("DROP TRIGGER \"{name}\"")))
                    .execute(&mut *tx)
                    .await?;
                triggers.push(sql);
            }
        }
    }
    let mut copied = BTreeMap::new();
    let mut total = 0;
    for (table, cols) in &tables {
        let n = copy_table(from, &mut tx, table, cols).await?;
        copied.insert(table.clone(), n);
        total += n;
    }
    match dest {
        Backend::Postgres => {
            // Identity columns: the next generated id follows the copied ones.
            let identities: Vec<(String, String)> = sqlx::query_as(
                "SELECT table_name::text, column_name::text FROM information_schema.columns \
                 WHERE table_schema = current_schema() AND is_identity = 'YES'",
            )
            .fetch_all(&mut *tx)
            .await?;
            for (t, c) in identities {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "SELECT setval(pg_get_serial_sequence('\"{t}\"', '{c}'), \
                     COALESCE((SELECT MAX(\"{c}\") FROM \"{t}\"), 0) + 1, false)"
                )))
                .execute(&mut *tx)
                .await?;
            }
        }
        Backend::Sqlite => {
            for sql in &triggers {
                sqlx::query(sqlx::AssertSqlSafe(sql.clone()))
                    .execute(&mut *tx)
                    .await?;
            }
        }
    }
    tx.commit().await?;
    let after = row_counts(to).await?;
    if after != copied {
        return Err(Error::Conflict(format!(
            "row counts differ after the copy: copied {copied:?}, destination holds {after:?}"
        )));
    }
    Ok(Migrated {
        tables: copied,
        rows: total,
    })
}

enum Value {
    Integer(Option<i64>),
    Float(Option<f64>),
    Text(Option<String>),
    Bytes(Option<Vec<u8>>),
}

async fn copy_table(
    from: &DbPool,
    to: &mut DbConn,
    table: &str,
    cols: &[(String, ValueClass)],
) -> Result<i64> {
    let names: Vec<String> = cols.iter().map(|(c, _)| format!("\"{c}\"")).collect();
    let list = names.join(", ");
    // In storage order: references are checked at commit, ids are kept.
    let select = format!("SELECT {list} FROM \"{table}\"");
    let mut rows = sqlx::query(sqlx::AssertSqlSafe(select)).fetch(from);
    let per_insert = (MAX_PARAMS / cols.len().max(1)).max(1);
    let mut batch: Vec<Vec<Value>> = Vec::with_capacity(per_insert);
    let mut n = 0i64;
    while let Some(row) = rows.try_next().await? {
        let mut values = Vec::with_capacity(cols.len());
        for (i, (column, class)) in cols.iter().enumerate() {
            let decode = |e: sqlx::Error| Error::Conflict(format!("{table}.{column}: {e}"));
            values.push(match class {
                ValueClass::Integer => Value::Integer(row.try_get(i).map_err(decode)?),
                ValueClass::Float => Value::Float(row.try_get(i).map_err(decode)?),
                ValueClass::Text => Value::Text(row.try_get(i).map_err(decode)?),
                ValueClass::Bytes => Value::Bytes(row.try_get(i).map_err(decode)?),
            });
        }
        batch.push(values);
        if batch.len() == per_insert {
            n += insert_batch(to, table, &list, cols.len(), std::mem::take(&mut batch)).await?;
        }
    }
    if !batch.is_empty() {
        n += insert_batch(to, table, &list, cols.len(), batch).await?;
    }
    Ok(n)
}

async fn insert_batch(
    to: &mut DbConn,
    table: &str,
    list: &str,
    width: usize,
    batch: Vec<Vec<Value>>,
) -> Result<i64> {
    let mut sql = format!("INSERT INTO \"{table}\" ({list}) VALUES ");
    let mut k = 0;
    for (r, _) in batch.iter().enumerate() {
        if r > 0 {
            sql.push_str(", ");
        }
        sql.push('(');
        for c in 0..width {
            if c > 0 {
                sql.push_str(", ");
            }
            k += 1;
            sql.push_str(&format!("${k}"));
        }
        sql.push(')');
    }
    let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
    let rows = batch.len() as i64;
    for row in batch {
        for v in row {
            q = match v {
                Value::Integer(x) => q.bind(x),
                Value::Float(x) => q.bind(x),
                Value::Text(x) => q.bind(x),
                Value::Bytes(x) => q.bind(x),
            };
        }
    }
    q.execute(&mut *to).await?;
    Ok(rows)
}
