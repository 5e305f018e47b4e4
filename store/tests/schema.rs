//! The schema's CHECK lists agree with the enums that carry them in code:
//! one list of label-version kinds and job statuses, tested against the
//! migrated SQLite schema.

use radlab_store::Store;
use radlab_store::jobs::JobStatus;
use radlab_store::labels::VersionKind;

/// The quoted values of the `CHECK (<column> IN (...))` in `sql`.
fn check_values(sql: &str, column: &str) -> Vec<String> {
    let needle = format!("CHECK ({column} IN (");
    let start = sql
        .find(&needle)
        .unwrap_or_else(|| panic!("no CHECK on {column} in {sql}"))
        + needle.len();
    let end = start + sql[start..].find(')').expect("closing parenthesis");
    sql[start..end]
        .split(',')
        .map(|v| v.trim().trim_matches('\'').to_string())
        .collect()
}

async fn table_sql(store: &Store, table: &str) -> String {
    sqlx::query_scalar("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = ?")
        .bind(table)
        .fetch_one(&store.pool)
        .await
        .expect("table sql")
}

#[tokio::test]
async fn version_kinds_and_job_statuses_match_the_schema() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}", dir.path().join("t.db").display());
    let store = Store::open(&url, dir.path()).await.unwrap();

    let kinds = check_values(&table_sql(&store, "label_versions").await, "kind");
    let want: Vec<String> = VersionKind::ALL
        .iter()
        .map(|k| k.as_str().to_string())
        .collect();
    assert_eq!(kinds, want, "label_versions.kind CHECK vs VersionKind::ALL");
    for k in VersionKind::ALL {
        let json = serde_json::to_value(k).unwrap();
        assert_eq!(json, k.as_str(), "serde name of {k:?}");
        assert_eq!(VersionKind::parse(k.as_str()), Some(k));
    }

    let statuses = check_values(&table_sql(&store, "jobs").await, "status");
    let want: Vec<String> = JobStatus::ALL
        .iter()
        .map(|s| s.as_str().to_string())
        .collect();
    assert_eq!(statuses, want, "jobs.status CHECK vs JobStatus::ALL");
    for s in JobStatus::ALL {
        assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
    }
}
