//! The two migration sets describe one schema: after migrating a fresh
//! SQLite file and a fresh PostgreSQL database, both have the same
//! migration versions, tables, columns (name, type, nullability, primary
//! key), foreign keys, indexes and triggers. Needs the test Postgres server
//! (`RADLAB_TEST_PG`, default the local one on 127.0.0.1:5432).

use std::collections::BTreeMap;

use radlab_store::Store;
use radlab_store::testdb;
use sqlx::Row;

/// table -> column -> (type, not null, position in the primary key or 0)
type Columns = BTreeMap<String, BTreeMap<String, (String, bool, i64)>>;

#[derive(Debug, Default, PartialEq)]
struct Schema {
    migrations: Vec<(i64, String)>,
    columns: Columns,
    /// (table, column) -> (referenced table, referenced column, on delete)
    foreign_keys: BTreeMap<(String, String), (String, String, String)>,
    /// index name -> (table, columns, unique)
    indexes: BTreeMap<String, (String, Vec<String>, bool)>,
    /// (table, columns) of every UNIQUE constraint or unique index
    unique: Vec<(String, Vec<String>)>,
    triggers: Vec<String>,
}

fn sqlite_type(t: &str) -> String {
    match t {
        "INTEGER" => "integer",
        "REAL" => "float",
        "TEXT" => "text",
        "BLOB" => "bytes",
        other => panic!("SQLite column type {other:?} has no Postgres twin"),
    }
    .into()
}

fn pg_type(t: &str) -> String {
    match t {
        "bigint" => "integer",
        "double precision" => "float",
        "text" => "text",
        "bytea" => "bytes",
        other => panic!("Postgres column type {other:?} has no SQLite twin"),
    }
    .into()
}

async fn sqlite_schema(pool: &sqlx::SqlitePool) -> Schema {
    let mut s = Schema {
        migrations: sqlx::query_as(
            "SELECT version, description FROM _sqlx_migrations ORDER BY version",
        )
        .fetch_all(pool)
        .await
        .unwrap(),
        ..Schema::default()
    };
    let tables: Vec<String> = sqlx::query_scalar(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' \
         AND name NOT LIKE '_sqlx%' ORDER BY name",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    for t in &tables {
        let cols = sqlx::query(sqlx::AssertSqlSafe(format!("PRAGMA table_info(\"{t}\")")))
            .fetch_all(pool)
            .await
            .unwrap();
        let entry = s.columns.entry(t.clone()).or_default();
        for c in cols {
            let name: String = c.get("name");
            let ty: String = c.get("type");
            let pk: i64 = c.get("pk");
            let notnull: i64 = c.get("notnull");
            entry.insert(name, (sqlite_type(&ty), notnull == 1 || pk > 0, pk));
        }
        let fks = sqlx::query(sqlx::AssertSqlSafe(format!(
            "PRAGMA foreign_key_list(\"{t}\")"
        )))
        .fetch_all(pool)
        .await
        .unwrap();
        for f in fks {
            let table: String = f.get("table");
            let from: String = f.get("from");
            let to: String = f.get("to");
            let on_delete: String = f.get("on_delete");
            s.foreign_keys
                .insert((t.clone(), from), (table, to, on_delete.to_uppercase()));
        }
        let idx = sqlx::query(sqlx::AssertSqlSafe(format!("PRAGMA index_list(\"{t}\")")))
            .fetch_all(pool)
            .await
            .unwrap();
        for i in idx {
            let name: String = i.get("name");
            let unique: i64 = i.get("unique");
            let origin: String = i.get("origin");
            let cols: Vec<String> = sqlx::query(sqlx::AssertSqlSafe(format!(
                "PRAGMA index_info(\"{name}\")"
            )))
            .fetch_all(pool)
            .await
            .unwrap()
            .iter()
            .map(|r| r.get::<String, _>("name"))
            .collect();
            match origin.as_str() {
                // CREATE INDEX: compared by name
                "c" => {
                    s.indexes
                        .insert(name, (t.clone(), cols.clone(), unique == 1));
                }
                // UNIQUE constraint
                "u" => s.unique.push((t.clone(), cols)),
                // primary key: already in the columns
                _ => {}
            }
        }
    }
    s.unique.sort();
    s.triggers =
        sqlx::query_scalar("SELECT name FROM sqlite_master WHERE type = 'trigger' ORDER BY name")
            .fetch_all(pool)
            .await
            .unwrap();
    s
}

async fn pg_schema(pool: &sqlx::PgPool) -> Schema {
    let mut s = Schema {
        migrations: sqlx::query_as(
            "SELECT version, description FROM _sqlx_migrations ORDER BY version",
        )
        .fetch_all(pool)
        .await
        .unwrap(),
        ..Schema::default()
    };
    let cols = sqlx::query(
        "SELECT table_name::text, column_name::text, data_type::text, is_nullable::text, \
                COALESCE(collation_name::text, '') \
         FROM information_schema.columns WHERE table_schema = 'public' AND table_name NOT LIKE '_sqlx%'",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    for c in cols {
        let t: String = c.get(0);
        let name: String = c.get(1);
        let ty: String = c.get(2);
        let nullable: String = c.get(3);
        let collation: String = c.get(4);
        // Text sorts by bytes, as SQLite's default BINARY collation does.
        if ty == "text" {
            assert_eq!(collation, "C", "{t}.{name} has collation {collation:?}");
        }
        s.columns
            .entry(t)
            .or_default()
            .insert(name, (pg_type(&ty), nullable == "NO", 0));
    }
    let pks = sqlx::query(
        "SELECT tc.table_name::text, k.column_name::text, k.ordinal_position::bigint \
         FROM information_schema.table_constraints tc \
         JOIN information_schema.key_column_usage k ON k.constraint_name = tc.constraint_name \
              AND k.table_name = tc.table_name \
         WHERE tc.constraint_type = 'PRIMARY KEY' AND tc.table_schema = 'public'",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    for p in pks {
        let t: String = p.get(0);
        let col: String = p.get(1);
        let pos: i64 = p.get(2);
        if let Some(c) = s.columns.get_mut(&t).and_then(|cols| cols.get_mut(&col)) {
            c.2 = pos;
        }
    }
    let fks = sqlx::query(
        "SELECT cl.relname::text, a.attname::text, rt.relname::text, ra.attname::text, c.confdeltype::text \
         FROM pg_constraint c \
         JOIN pg_class cl ON cl.oid = c.conrelid JOIN pg_class rt ON rt.oid = c.confrelid \
         JOIN pg_attribute a ON a.attrelid = c.conrelid AND a.attnum = c.conkey[1] \
         JOIN pg_attribute ra ON ra.attrelid = c.confrelid AND ra.attnum = c.confkey[1] \
         WHERE c.contype = 'f'",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    for f in fks {
        let action = match f.get::<String, _>(4).as_str() {
            "a" => "NO ACTION",
            "r" => "RESTRICT",
            "c" => "CASCADE",
            "n" => "SET NULL",
            "d" => "SET DEFAULT",
            other => panic!("on delete {other}"),
        };
        s.foreign_keys.insert(
            (f.get(0), f.get(1)),
            (f.get(2), f.get(3), action.to_string()),
        );
    }
    let idx = sqlx::query(
        "SELECT i.relname::text, t.relname::text, ix.indisunique, ix.indisprimary, \
                (SELECT COUNT(*) FROM pg_constraint c WHERE c.conindid = ix.indexrelid AND c.contype = 'u'), \
                ARRAY(SELECT a.attname::text FROM unnest(ix.indkey) WITH ORDINALITY k(attnum, n) \
                      JOIN pg_attribute a ON a.attrelid = t.oid AND a.attnum = k.attnum ORDER BY k.n) \
         FROM pg_index ix JOIN pg_class i ON i.oid = ix.indexrelid JOIN pg_class t ON t.oid = ix.indrelid \
         JOIN pg_namespace ns ON ns.oid = t.relnamespace \
         WHERE ns.nspname = 'public' AND t.relname NOT LIKE '_sqlx%'",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    for i in idx {
        let name: String = i.get(0);
        let table: String = i.get(1);
        let unique: bool = i.get(2);
        let primary: bool = i.get(3);
        let constraint: i64 = i.get(4);
        let cols: Vec<String> = i.get(5);
        if primary {
            continue;
        }
        if constraint > 0 {
            s.unique.push((table, cols));
        } else {
            s.indexes.insert(name, (table, cols, unique));
        }
    }
    s.unique.sort();
    s.triggers = sqlx::query_scalar(
        "SELECT tgname::text FROM pg_trigger WHERE NOT tgisinternal ORDER BY tgname",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    s
}

#[tokio::test]
async fn sqlite_and_postgres_migrations_describe_the_same_schema() {
    let dir = tempfile::tempdir().unwrap();
    let sqlite_url = format!("sqlite://{}", dir.path().join("t.db").display());
    drop(Store::open(&sqlite_url, dir.path()).await.unwrap());
    let admin = testdb::postgres_admin_url();
    let pg_url = testdb::create_postgres_db(&admin).await.unwrap();
    drop(Store::open(&pg_url, dir.path()).await.unwrap());

    let lite = sqlite_schema(&sqlx::SqlitePool::connect(&sqlite_url).await.unwrap()).await;
    let pg = pg_schema(&sqlx::PgPool::connect(&pg_url).await.unwrap()).await;
    testdb::drop_postgres_db(&admin, &pg_url).await.unwrap();

    assert!(lite.columns.len() >= 30, "{} tables", lite.columns.len());
    assert_eq!(lite.migrations, pg.migrations, "migration versions");
    let lt: Vec<_> = lite.columns.keys().collect();
    let pt: Vec<_> = pg.columns.keys().collect();
    assert_eq!(lt, pt, "tables");
    for (t, cols) in &lite.columns {
        assert_eq!(
            cols, &pg.columns[t],
            "columns of {t}: SQLite left, Postgres right"
        );
    }
    assert_eq!(lite.foreign_keys, pg.foreign_keys, "foreign keys");
    assert_eq!(lite.indexes, pg.indexes, "indexes");
    assert_eq!(lite.unique, pg.unique, "unique constraints");
    assert_eq!(lite.triggers, pg.triggers, "triggers");
}
