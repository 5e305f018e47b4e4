//! Drafts, scan edits with optimistic concurrency, edit history and undo,
//! review states and comments.
//!
//! A draft's parent is a published version (a pipeline output or a
//! published draft), which never changes, so a draft stores only its
//! overlay (`draft_boxes`: the current state of every box it touched, by
//! `box_id`) and reads resolve parent + overlay. Each edited scan has a
//! revision (`draft_scan_revisions`); its ETag is
//! `"<version>-<timestamp_us>-<revision>"`. An edit's first statement bumps
//! the revision, which takes SQLite's write lock, so two writers of one
//! scan are serialised and the second sees a stale revision: nothing is
//! ever silently overwritten. Publishing writes the resolved boxes into
//! `label_boxes` under the draft's own id; from then on it is an ordinary
//! immutable version.
//!
//! Every function takes a connection so callers compose one transaction.

use std::collections::{BTreeMap, HashMap, HashSet};

use crate::{Backend, DbConn};
use radlab_core::labels::{LabelBox, LabelFrame};
use serde::{Deserialize, Serialize};
use sqlx::FromRow;

use crate::labels::{BOX_COLS, BoxDbRow, EditState, LabelVersion, frame_str};
use crate::{Error, Result};

/// Who did it.
#[derive(Debug, Clone)]
pub struct Author<'a> {
    pub user_id: Option<i64>,
    pub name: &'a str,
}

/// The id of a stored box: its own, or `<frame_timestamp_us>.<ordinal>`
/// for pipeline output (the same expression is used in SQL by [`publish`]).
pub fn derived_box_id(frame_timestamp_us: i64, ordinal: i64) -> String {
    format!("{frame_timestamp_us}.{ordinal}")
}

/// The ETag of a scan state.
pub fn etag(version: i64, frame_timestamp_us: i64, revision: i64) -> String {
    format!("\"{version}-{frame_timestamp_us}-{revision}\"")
}

/// A changed field set of an `update` op. `track_id: Some(None)` removes the
/// box from its track.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BoxChanges {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub l: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub w: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub h: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vx: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vy: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_us: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track_id: Option<Option<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keyframe: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

impl BoxChanges {
    /// Applies the changes to `b`. A geometric change of an interpolated
    /// or proposed box makes it manual (an annotator now owns it).
    pub fn apply(&self, b: &mut LabelBox) {
        let geometric = self.x.is_some()
            || self.y.is_some()
            || self.yaw.is_some()
            || self.l.is_some()
            || self.w.is_some();
        macro_rules! set {
            ($f:ident) => {
                if let Some(v) = self.$f {
                    b.$f = v;
                }
            };
            (opt $f:ident) => {
                if let Some(v) = self.$f {
                    b.$f = Some(v);
                }
            };
        }
        set!(x);
        set!(y);
        set!(yaw);
        set!(l);
        set!(w);
        set!(opt z);
        set!(opt h);
        set!(opt vx);
        set!(opt vy);
        set!(opt score);
        set!(opt t_us);
        set!(opt keyframe);
        if let Some(c) = &self.class {
            b.class = c.clone();
        }
        if let Some(t) = &self.track_id {
            b.track_id = t.clone();
        }
        if let Some(s) = &self.source {
            b.source = Some(s.clone());
        } else if geometric && matches!(b.source.as_deref(), Some("interpolated" | "proposal")) {
            b.source = Some("manual".into());
        }
    }
}

/// One edit operation on a scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "lowercase")]
pub enum EditOp {
    /// Adds a box; its `box_id` must be new in the scan (assigned when absent).
    Add {
        r#box: LabelBox,
    },
    Update {
        box_id: String,
        set: BoxChanges,
    },
    Delete {
        box_id: String,
    },
    /// Sets a box to exactly this state (`None`: absent). Used by undo,
    /// interpolation, split and merge.
    Put {
        box_id: String,
        r#box: Option<LabelBox>,
    },
}

/// Why an edit was refused.
#[derive(Debug, thiserror::Error)]
pub enum EditError {
    /// The caller's revision is not the scan's.
    #[error("the scan changed since revision {expected}")]
    Stale { expected: i64 },
    #[error("label version {0} is published and can no longer be edited")]
    Published(i64),
    /// Op `index` cannot apply: `field` names what is wrong.
    #[error("ops[{index}].{field}: {message}")]
    BadOp {
        index: usize,
        field: &'static str,
        message: String,
    },
    /// The boxes an undo would restore changed since the edit.
    #[error("{0}")]
    UndoConflict(String),
    #[error(transparent)]
    Store(#[from] Error),
}

impl From<sqlx::Error> for EditError {
    fn from(e: sqlx::Error) -> Self {
        EditError::Store(Error::Db(e))
    }
}

/// A box of a resolved scan with where it sits in the order.
#[derive(Debug, Clone)]
struct Placed {
    /// `None`: deleted by the draft (its slot is kept so an undo restores it in place).
    b: Option<LabelBox>,
    parent_ordinal: Option<i64>,
    seq: i64,
}

/// A scan of a version as an editor sees it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScanState {
    pub timestamp_us: i64,
    /// Every box has its `box_id` set.
    pub boxes: Vec<LabelBox>,
    pub revision: i64,
    pub etag: String,
}

#[derive(FromRow)]
struct OrdRow {
    ordinal: i64,
    #[sqlx(flatten)]
    b: BoxDbRow,
}

fn with_ordinal() -> String {
    BOX_COLS.replacen("SELECT ", "SELECT ordinal, ", 1)
}

fn stored_box(r: OrdRow) -> (i64, i64, LabelBox) {
    let ordinal = r.ordinal;
    let (ts, mut b) = r.b.into_box();
    if b.box_id.is_none() {
        b.box_id = Some(derived_box_id(ts, ordinal));
    }
    (ts, ordinal, b)
}

/// The version row's editing facts: `(edit_state, parent, frame)`.
async fn version_facts(
    conn: &mut DbConn,
    version: i64,
) -> Result<(EditState, Option<i64>, LabelFrame)> {
    let row: Option<(String, String, String)> = sqlx::query_as(
        "SELECT edit_state, parents_json, frame FROM label_versions WHERE id = $1 AND state = 'ready'",
    )
    .bind(version)
    .fetch_optional(&mut *conn)
    .await?;
    let (state, parents, frame) = row.ok_or(Error::NotFound {
        what: "label version",
        id: version.to_string(),
    })?;
    let parents: Vec<i64> = serde_json::from_str(&parents).map_err(|e| Error::Corrupt {
        table: "label_versions",
        column: "parents_json",
        message: e.to_string(),
    })?;
    let frame = if frame == "radar" {
        LabelFrame::Radar
    } else {
        LabelFrame::Lidar
    };
    let state = if state == "draft" {
        EditState::Draft
    } else {
        EditState::Published
    };
    Ok((state, parents.first().copied(), frame))
}

/// Whether `version` is a draft.
pub async fn edit_state(conn: &mut DbConn, version: i64) -> Result<EditState> {
    Ok(version_facts(conn, version).await?.0)
}

/// Creates a draft of the published version `parent`: same sequence, kind
/// and frame, `parents = [parent]`, no boxes of its own yet.
pub async fn create_draft(
    conn: &mut DbConn,
    parent: &LabelVersion,
    author: &Author<'_>,
    now_us: i64,
) -> Result<i64> {
    if parent.edit_state == EditState::Draft {
        return Err(Error::Conflict(format!(
            "label version {} is a draft: publish it first, then draft from it (a draft's parent never changes)",
            parent.id
        )));
    }
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO label_versions (sequence_id, kind, frame, parents_json, job_id, params_json, code_version, \
         creator, created_us, stats_json, created_by, edit_state) \
         VALUES ($1, $2, $3, $4, NULL, '{}', $5, $6, $7, $8, $9, 'draft') RETURNING id",
    )
    .bind(parent.sequence_id)
    .bind(parent.kind.as_str())
    .bind(frame_str(parent.frame))
    .bind(format!("[{}]", parent.id))
    .bind(crate::CODE_VERSION)
    .bind(author.name)
    .bind(now_us)
    .bind(parent.stats.to_string())
    .bind(author.user_id)
    .fetch_one(&mut *conn)
    .await?;
    Ok(id)
}

async fn revision_of(conn: &mut DbConn, version: i64, ts: i64) -> Result<i64> {
    Ok(sqlx::query_scalar(
        "SELECT revision FROM draft_scan_revisions WHERE label_version_id = $1 AND frame_timestamp_us = $2",
    )
    .bind(version)
    .bind(ts)
    .fetch_optional(&mut *conn)
    .await?
    .unwrap_or(0))
}

async fn stored_scan(conn: &mut DbConn, version: i64, ts: i64) -> Result<Vec<(i64, LabelBox)>> {
    let rows: Vec<OrdRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{} WHERE label_version_id = $1 AND frame_timestamp_us = $2 ORDER BY ordinal",
        with_ordinal()
    )))
    .bind(version)
    .bind(ts)
    .fetch_all(&mut *conn)
    .await?;
    Ok(rows
        .into_iter()
        .map(|r| {
            let (_, o, b) = stored_box(r);
            (o, b)
        })
        .collect())
}

#[derive(FromRow)]
struct OverlayRow {
    frame_timestamp_us: i64,
    box_id: String,
    box_json: Option<String>,
    parent_ordinal: Option<i64>,
    seq: i64,
}

fn parse_overlay_box(json: &str) -> Result<LabelBox> {
    serde_json::from_str(json).map_err(|e| Error::Corrupt {
        table: "draft_boxes",
        column: "box_json",
        message: e.to_string(),
    })
}

async fn overlay_rows(conn: &mut DbConn, version: i64, ts: Option<i64>) -> Result<Vec<OverlayRow>> {
    let rows =
        match ts {
            Some(ts) => sqlx::query_as(
                "SELECT frame_timestamp_us, box_id, box_json, parent_ordinal, seq FROM draft_boxes \
             WHERE label_version_id = $1 AND frame_timestamp_us = $2",
            )
            .bind(version)
            .bind(ts)
            .fetch_all(&mut *conn)
            .await?,
            None => sqlx::query_as(
                "SELECT frame_timestamp_us, box_id, box_json, parent_ordinal, seq FROM draft_boxes \
             WHERE label_version_id = $1",
            )
            .bind(version)
            .fetch_all(&mut *conn)
            .await?,
        };
    Ok(rows)
}

/// Parent boxes overlaid with the draft's rows, in order: parent order,
/// then added boxes in the order they were added. Deleted boxes are kept
/// as `b: None`.
fn resolve(parent: Vec<(i64, LabelBox)>, overlay: Vec<OverlayRow>) -> Result<Vec<Placed>> {
    let mut over: HashMap<String, OverlayRow> =
        overlay.into_iter().map(|r| (r.box_id.clone(), r)).collect();
    let mut out = Vec::with_capacity(parent.len());
    for (ordinal, b) in parent {
        let id = b.box_id.clone().expect("stored boxes have ids");
        match over.remove(&id) {
            None => out.push(Placed {
                b: Some(b),
                parent_ordinal: Some(ordinal),
                seq: 0,
            }),
            Some(r) => out.push(Placed {
                b: r.box_json.as_deref().map(parse_overlay_box).transpose()?,
                parent_ordinal: Some(ordinal),
                seq: r.seq,
            }),
        }
    }
    let mut added: Vec<OverlayRow> = over.into_values().collect();
    added.sort_by_key(|r| (r.parent_ordinal.unwrap_or(i64::MAX), r.seq));
    for r in added {
        out.push(Placed {
            b: r.box_json.as_deref().map(parse_overlay_box).transpose()?,
            parent_ordinal: r.parent_ordinal,
            seq: r.seq,
        });
    }
    Ok(out)
}

async fn resolved_scan(
    conn: &mut DbConn,
    version: i64,
    ts: i64,
) -> Result<(EditState, Vec<Placed>)> {
    let (state, parent, _) = version_facts(conn, version).await?;
    if state == EditState::Published {
        let boxes = stored_scan(conn, version, ts).await?;
        return Ok((
            state,
            boxes
                .into_iter()
                .map(|(o, b)| Placed {
                    b: Some(b),
                    parent_ordinal: Some(o),
                    seq: 0,
                })
                .collect(),
        ));
    }
    let parent = parent.ok_or_else(|| Error::Corrupt {
        table: "label_versions",
        column: "parents_json",
        message: format!("draft {version} has no parent"),
    })?;
    let base = stored_scan(conn, parent, ts).await?;
    let over = overlay_rows(conn, version, Some(ts)).await?;
    Ok((state, resolve(base, over)?))
}

/// One scan of any version as an editor sees it (every box with its id).
pub async fn scan_state(conn: &mut DbConn, version: i64, ts: i64) -> Result<ScanState> {
    let (_, placed) = resolved_scan(conn, version, ts).await?;
    let revision = revision_of(conn, version, ts).await?;
    Ok(ScanState {
        timestamp_us: ts,
        boxes: placed.into_iter().filter_map(|p| p.b).collect(),
        revision,
        etag: etag(version, ts, revision),
    })
}

/// What an applied edit produced.
#[derive(Debug, Clone)]
pub struct Applied {
    pub edit_id: i64,
    pub state: ScanState,
}

/// The kind of an edit, as recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EditAction {
    Patch,
    Interpolate,
    Split,
    Merge,
    Undo,
}

impl EditAction {
    fn as_str(self) -> &'static str {
        match self {
            EditAction::Patch => "patch",
            EditAction::Interpolate => "interpolate",
            EditAction::Split => "split",
            EditAction::Merge => "merge",
            EditAction::Undo => "undo",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Touched {
    box_id: String,
    r#box: Option<LabelBox>,
}

/// Applies `ops` to scan `ts` of the draft `version` in the caller's
/// transaction. `expected_revision: Some(r)` refuses the edit unless the
/// scan is at revision `r` (the If-Match of an editor); `None` applies to
/// whatever is current (server-side operations that read the state inside
/// the same transaction). `undoes` links an undo to the edit it reverts.
#[allow(clippy::too_many_arguments)]
pub async fn apply_edit(
    conn: &mut DbConn,
    version: i64,
    ts: i64,
    expected_revision: Option<i64>,
    ops: &[EditOp],
    action: EditAction,
    undoes: Option<i64>,
    author: &Author<'_>,
    now_us: i64,
) -> Result<Applied, EditError> {
    // The first statement writes, taking the write lock before anything is read.
    let revision: i64 = sqlx::query_scalar(
        "INSERT INTO draft_scan_revisions (label_version_id, frame_timestamp_us, revision) VALUES ($1, $2, 1) \
         ON CONFLICT (label_version_id, frame_timestamp_us) DO UPDATE SET revision = draft_scan_revisions.revision + 1 RETURNING revision",
    )
    .bind(version)
    .bind(ts)
    .fetch_one(&mut *conn)
    .await?;
    let (state, placed) = resolved_scan(conn, version, ts).await?;
    if state == EditState::Published {
        return Err(EditError::Published(version));
    }
    if let Some(expected) = expected_revision
        && revision - 1 != expected
    {
        return Err(EditError::Stale { expected });
    }
    let mut slots: HashMap<String, Placed> = HashMap::with_capacity(placed.len());
    for p in placed {
        let id = match &p.b {
            Some(b) => b.box_id.clone().expect("resolved boxes have ids"),
            None => continue,
        };
        slots.insert(id, p);
    }
    // Deleted slots of this scan keep their parent position.
    let deleted: Vec<(String, Option<i64>, i64)> = sqlx::query_as(
        "SELECT box_id, parent_ordinal, seq FROM draft_boxes WHERE label_version_id = $1 AND frame_timestamp_us = $2 \
         AND box_json IS NULL",
    )
    .bind(version)
    .bind(ts)
    .fetch_all(&mut *conn)
    .await?;
    for (id, parent_ordinal, seq) in deleted {
        slots.entry(id).or_insert(Placed {
            b: None,
            parent_ordinal,
            seq,
        });
    }
    // SQLite: the upsert above holds the database's write lock, so the
    // draft's sequence counter and the next edit id below are read by one
    // writer at a time. Postgres locks rows: lock the version's row (edits
    // of one draft run one at a time, as on SQLite) and take the edit id
    // from the table's identity sequence.
    let backend = Backend::of_conn(conn);
    if backend == Backend::Postgres {
        sqlx::query("SELECT id FROM label_versions WHERE id = $1 FOR UPDATE")
            .bind(version)
            .fetch_optional(&mut *conn)
            .await?;
    }
    let mut seq: i64 = sqlx::query_scalar(
        "SELECT COALESCE(MAX(seq), 0) FROM draft_boxes WHERE label_version_id = $1",
    )
    .bind(version)
    .fetch_one(&mut *conn)
    .await?;
    let edit_id: i64 = sqlx::query_scalar(match backend {
        Backend::Sqlite => "SELECT COALESCE(MAX(id), 0) + 1 FROM draft_edits",
        Backend::Postgres => "SELECT nextval(pg_get_serial_sequence('draft_edits', 'id'))",
    })
    .fetch_one(&mut *conn)
    .await?;
    let mut before: BTreeMap<String, Option<LabelBox>> = BTreeMap::new();
    for (index, op) in ops.iter().enumerate() {
        let bad = |field: &'static str, message: String| EditError::BadOp {
            index,
            field,
            message,
        };
        let (id, new_box) = match op {
            EditOp::Add { r#box } => {
                let id = r#box
                    .box_id
                    .clone()
                    .unwrap_or_else(|| format!("e{edit_id}.{index}"));
                if slots.get(&id).is_some_and(|p| p.b.is_some()) {
                    return Err(bad(
                        "box.box_id",
                        format!("box {id:?} already exists in scan {ts}"),
                    ));
                }
                let mut b = r#box.clone();
                b.box_id = Some(id.clone());
                if b.source.is_none() {
                    b.source = Some("manual".into());
                }
                (id, Some(b))
            }
            EditOp::Update { box_id, set } => {
                let Some(mut b) = slots.get(box_id).and_then(|p| p.b.clone()) else {
                    return Err(bad("box_id", format!("no box {box_id:?} in scan {ts}")));
                };
                set.apply(&mut b);
                (box_id.clone(), Some(b))
            }
            EditOp::Delete { box_id } => {
                if slots.get(box_id).is_none_or(|p| p.b.is_none()) {
                    return Err(bad("box_id", format!("no box {box_id:?} in scan {ts}")));
                }
                (box_id.clone(), None)
            }
            EditOp::Put { box_id, r#box } => {
                let b = r#box.clone().map(|mut b| {
                    b.box_id = Some(box_id.clone());
                    b
                });
                (box_id.clone(), b)
            }
        };
        let slot = slots.entry(id.clone()).or_insert_with(|| {
            seq += 1;
            Placed {
                b: None,
                parent_ordinal: None,
                seq,
            }
        });
        before.entry(id).or_insert_with(|| slot.b.clone());
        slot.b = new_box;
    }
    // Write the overlay row of every touched box.
    let mut before_list: Vec<Touched> = Vec::with_capacity(before.len());
    let mut after: Vec<Touched> = Vec::with_capacity(before.len());
    for (id, prev) in before {
        let slot = &slots[&id];
        let json = slot
            .b
            .as_ref()
            .map(|b| serde_json::to_string(b).expect("boxes serialise"));
        sqlx::query(
            "INSERT INTO draft_boxes (label_version_id, frame_timestamp_us, box_id, track_id, box_json, parent_ordinal, seq) \
             VALUES ($1, $2, $3, $4, $5, $6, $7) ON CONFLICT (label_version_id, frame_timestamp_us, box_id) DO UPDATE SET \
             track_id = excluded.track_id, box_json = excluded.box_json",
        )
        .bind(version)
        .bind(ts)
        .bind(&id)
        .bind(slot.b.as_ref().and_then(|b| b.track_id.clone()))
        .bind(&json)
        .bind(slot.parent_ordinal)
        .bind(slot.seq)
        .execute(&mut *conn)
        .await?;
        after.push(Touched {
            box_id: id.clone(),
            r#box: slot.b.clone(),
        });
        before_list.push(Touched {
            box_id: id,
            r#box: prev,
        });
    }
    sqlx::query(
        "INSERT INTO draft_edits (id, label_version_id, frame_timestamp_us, user_id, user_name, created_us, action, \
         ops_json, before_json, after_json, undoes) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11)",
    )
    .bind(edit_id)
    .bind(version)
    .bind(ts)
    .bind(author.user_id)
    .bind(author.name)
    .bind(now_us)
    .bind(action.as_str())
    .bind(serde_json::to_string(ops).expect("ops serialise"))
    .bind(serde_json::to_string(&before_list).expect("boxes serialise"))
    .bind(serde_json::to_string(&after).expect("boxes serialise"))
    .bind(undoes)
    .execute(&mut *conn)
    .await?;
    if let Some(u) = undoes {
        sqlx::query("UPDATE draft_edits SET undone_by = $1 WHERE id = $2")
            .bind(edit_id)
            .bind(u)
            .execute(&mut *conn)
            .await?;
    }
    let state = scan_state(conn, version, ts).await?;
    Ok(Applied { edit_id, state })
}

/// One recorded edit.
#[derive(Debug, Clone, Serialize)]
pub struct EditRecord {
    pub edit_id: i64,
    pub timestamp_us: i64,
    pub user: String,
    pub created_us: i64,
    pub action: EditAction,
    pub ops: Vec<EditOp>,
    pub undoes: Option<i64>,
    pub undone_by: Option<i64>,
}

#[derive(FromRow)]
struct EditRow {
    id: i64,
    frame_timestamp_us: i64,
    user_name: String,
    created_us: i64,
    action: String,
    ops_json: String,
    undoes: Option<i64>,
    undone_by: Option<i64>,
}

fn action_of(s: &str) -> EditAction {
    match s {
        "interpolate" => EditAction::Interpolate,
        "split" => EditAction::Split,
        "merge" => EditAction::Merge,
        "undo" => EditAction::Undo,
        _ => EditAction::Patch,
    }
}

/// A draft's edits, newest first, and their total.
pub async fn history(
    conn: &mut DbConn,
    version: i64,
    offset: i64,
    limit: i64,
) -> Result<(Vec<EditRecord>, i64)> {
    let total: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM draft_edits WHERE label_version_id = $1")
            .bind(version)
            .fetch_one(&mut *conn)
            .await?;
    let rows: Vec<EditRow> = sqlx::query_as(
        "SELECT id, frame_timestamp_us, user_name, created_us, action, ops_json, undoes, undone_by FROM draft_edits \
         WHERE label_version_id = $1 ORDER BY id DESC LIMIT $2 OFFSET $3",
    )
    .bind(version)
    .bind(limit)
    .bind(offset)
    .fetch_all(&mut *conn)
    .await?;
    let items = rows
        .into_iter()
        .map(|r| {
            Ok(EditRecord {
                edit_id: r.id,
                timestamp_us: r.frame_timestamp_us,
                user: r.user_name,
                created_us: r.created_us,
                action: action_of(&r.action),
                ops: serde_json::from_str(&r.ops_json).map_err(|e| Error::Corrupt {
                    table: "draft_edits",
                    column: "ops_json",
                    message: e.to_string(),
                })?,
                undoes: r.undoes,
                undone_by: r.undone_by,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((items, total))
}

/// Undoes edit `edit_id` of `version` by a new edit restoring every box it
/// touched, provided each is still as that edit left it. Undoing an undo
/// redoes.
pub async fn undo(
    conn: &mut DbConn,
    version: i64,
    edit_id: i64,
    author: &Author<'_>,
    now_us: i64,
) -> Result<Applied, EditError> {
    let row: Option<(i64, String, String, Option<i64>)> = sqlx::query_as(
        "SELECT frame_timestamp_us, before_json, after_json, undone_by FROM draft_edits WHERE id = $1 AND label_version_id = $2",
    )
    .bind(edit_id)
    .bind(version)
    .fetch_optional(&mut *conn)
    .await?;
    let (ts, before, after, undone_by) = row.ok_or(Error::NotFound {
        what: "edit",
        id: format!("{edit_id} of label version {version}"),
    })?;
    if let Some(u) = undone_by {
        return Err(EditError::UndoConflict(format!(
            "edit {edit_id} was already undone by edit {u}"
        )));
    }
    let corrupt = |e: serde_json::Error| Error::Corrupt {
        table: "draft_edits",
        column: "before_json",
        message: e.to_string(),
    };
    let before: Vec<Touched> = serde_json::from_str(&before).map_err(corrupt)?;
    let after: Vec<Touched> = serde_json::from_str(&after).map_err(corrupt)?;
    let current = scan_state(conn, version, ts).await?;
    let now: HashMap<&str, &LabelBox> = current
        .boxes
        .iter()
        .map(|b| (b.box_id.as_deref().unwrap_or(""), b))
        .collect();
    for t in &after {
        let cur = now.get(t.box_id.as_str()).copied();
        if cur != t.r#box.as_ref() {
            return Err(EditError::UndoConflict(format!(
                "box {:?} of scan {ts} changed after edit {edit_id}: undo that change first",
                t.box_id
            )));
        }
    }
    let ops: Vec<EditOp> = before
        .into_iter()
        .map(|t| EditOp::Put {
            box_id: t.box_id,
            r#box: t.r#box,
        })
        .collect();
    apply_edit(
        conn,
        version,
        ts,
        None,
        &ops,
        EditAction::Undo,
        Some(edit_id),
        author,
        now_us,
    )
    .await
}

/// Every box of track `track_id` in `version` with its scan timestamp, in
/// scan order.
pub async fn track_boxes(
    conn: &mut DbConn,
    version: i64,
    track_id: &str,
) -> Result<Vec<(i64, LabelBox)>> {
    let (state, parent, _) = version_facts(conn, version).await?;
    let base_version = match state {
        EditState::Published => version,
        EditState::Draft => parent.unwrap_or(version),
    };
    let rows: Vec<OrdRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{} WHERE label_version_id = $1 AND track_id = $2 ORDER BY frame_timestamp_us, ordinal",
        with_ordinal()
    )))
    .bind(base_version)
    .bind(track_id)
    .fetch_all(&mut *conn)
    .await?;
    let mut out: Vec<(i64, LabelBox)> = Vec::new();
    if state == EditState::Published {
        out.extend(rows.into_iter().map(|r| {
            let (ts, _, b) = stored_box(r);
            (ts, b)
        }));
        return Ok(out);
    }
    let over = overlay_rows(conn, version, None).await?;
    let touched: HashSet<(i64, &str)> = over
        .iter()
        .map(|r| (r.frame_timestamp_us, r.box_id.as_str()))
        .collect();
    for r in rows {
        let (ts, _, b) = stored_box(r);
        if !touched.contains(&(ts, b.box_id.as_deref().unwrap_or(""))) {
            out.push((ts, b));
        }
    }
    for r in &over {
        if let Some(j) = &r.box_json {
            let b = parse_overlay_box(j)?;
            if b.track_id.as_deref() == Some(track_id) {
                out.push((r.frame_timestamp_us, b));
            }
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.box_id.cmp(&b.1.box_id)));
    Ok(out)
}

/// A scan of a version in the editor's scan list.
#[derive(Debug, Clone, Serialize)]
pub struct ScanSummary {
    pub timestamp_us: i64,
    pub num_boxes: i64,
    pub review_state: ReviewState,
}

/// The review state of a scan or track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ReviewState {
    Unreviewed,
    Accepted,
    Rejected,
    NeedsFix,
}

impl ReviewState {
    /// The schema's CHECK list (unreviewed is the absence of a row).
    pub const STORED: [ReviewState; 3] = [
        ReviewState::Accepted,
        ReviewState::Rejected,
        ReviewState::NeedsFix,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            ReviewState::Unreviewed => "unreviewed",
            ReviewState::Accepted => "accepted",
            ReviewState::Rejected => "rejected",
            ReviewState::NeedsFix => "needs_fix",
        }
    }

    fn parse(s: &str) -> ReviewState {
        match s {
            "accepted" => ReviewState::Accepted,
            "rejected" => ReviewState::Rejected,
            "needs_fix" => ReviewState::NeedsFix,
            _ => ReviewState::Unreviewed,
        }
    }
}

/// The scans of a version (for a draft: its parent's plus any it added
/// boxes to) with box counts and review states, in time order.
pub async fn version_scans(
    conn: &mut DbConn,
    version: i64,
    offset: i64,
    limit: i64,
) -> Result<(Vec<ScanSummary>, i64)> {
    let (state, parent, _) = version_facts(conn, version).await?;
    let base = match state {
        EditState::Published => version,
        EditState::Draft => parent.unwrap_or(version),
    };
    let mut counts: BTreeMap<i64, i64> = sqlx::query_as::<_, (i64, i64)>(
        "SELECT s.frame_timestamp_us, (SELECT COUNT(*) FROM label_boxes b WHERE b.label_version_id = s.label_version_id \
         AND b.frame_timestamp_us = s.frame_timestamp_us) FROM label_scans s WHERE s.label_version_id = $1",
    )
    .bind(base)
    .fetch_all(&mut *conn)
    .await?
    .into_iter()
    .collect();
    if state == EditState::Draft {
        for r in overlay_rows(conn, version, None).await? {
            let c = counts.entry(r.frame_timestamp_us).or_insert(0);
            match (r.parent_ordinal.is_some(), r.box_json.is_some()) {
                (false, true) => *c += 1,
                (true, false) => *c -= 1,
                _ => {}
            }
        }
    }
    let reviews: HashMap<i64, String> = sqlx::query_as::<_, (i64, String)>(
        "SELECT frame_timestamp_us, state FROM scan_reviews WHERE label_version_id = $1",
    )
    .bind(version)
    .fetch_all(&mut *conn)
    .await?
    .into_iter()
    .collect();
    let total = counts.len() as i64;
    let items = counts
        .into_iter()
        .skip(offset.max(0) as usize)
        .take(limit.max(0) as usize)
        .map(|(ts, n)| ScanSummary {
            timestamp_us: ts,
            num_boxes: n,
            review_state: reviews
                .get(&ts)
                .map(|s| ReviewState::parse(s))
                .unwrap_or(ReviewState::Unreviewed),
        })
        .collect();
    Ok((items, total))
}

/// Publishes the draft `version`: its resolved boxes and scans are written
/// under its own id, its stats computed, and it becomes immutable.
pub async fn publish(
    conn: &mut DbConn,
    version: i64,
    author: &Author<'_>,
    now_us: i64,
) -> Result<()> {
    let (state, parent, _) = version_facts(conn, version).await?;
    if state == EditState::Published {
        return Err(Error::Conflict(format!(
            "label version {version} is already published"
        )));
    }
    let parent = parent.ok_or_else(|| Error::Corrupt {
        table: "label_versions",
        column: "parents_json",
        message: format!("draft {version} has no parent"),
    })?;
    sqlx::query(
        "INSERT INTO label_scans (label_version_id, frame_timestamp_us, ego_vx_mps, ego_vy_mps) \
         SELECT $1, frame_timestamp_us, ego_vx_mps, ego_vy_mps FROM label_scans WHERE label_version_id = $2",
    )
    .bind(version)
    .bind(parent)
    .execute(&mut *conn)
    .await?;
    sqlx::query(
        "INSERT INTO label_scans (label_version_id, frame_timestamp_us) \
         SELECT DISTINCT $1, frame_timestamp_us FROM draft_boxes WHERE label_version_id = $1 AND box_json IS NOT NULL \
         ON CONFLICT DO NOTHING",
    )
    .bind(version)
    .execute(&mut *conn)
    .await?;
    // The parent's boxes the draft did not touch, with their ids made explicit.
    sqlx::query(
        "INSERT INTO label_boxes (label_version_id, frame_timestamp_us, ordinal, track_id, class, x, y, z, yaw, l, w, h, \
         vx, vy, score, t_us, doppler_v_long, doppler_pairs_used, doppler_pairs_total, source, num_points, \
         doppler_v_long_std, box_id, keyframe) \
         SELECT $1, p.frame_timestamp_us, p.ordinal, p.track_id, p.class, p.x, p.y, p.z, p.yaw, p.l, p.w, p.h, \
         p.vx, p.vy, p.score, p.t_us, p.doppler_v_long, p.doppler_pairs_used, p.doppler_pairs_total, p.source, \
         p.num_points, p.doppler_v_long_std, COALESCE(p.box_id, p.frame_timestamp_us || '.' || p.ordinal), p.keyframe \
         FROM label_boxes p WHERE p.label_version_id = $2 AND NOT EXISTS (SELECT 1 FROM draft_boxes d \
         WHERE d.label_version_id = $1 AND d.frame_timestamp_us = p.frame_timestamp_us \
         AND d.box_id = COALESCE(p.box_id, p.frame_timestamp_us || '.' || p.ordinal))",
    )
    .bind(version)
    .bind(parent)
    .execute(&mut *conn)
    .await?;
    // The touched ones as the draft left them: in the parent's slot, added
    // boxes after every parent box.
    let rows = overlay_rows(conn, version, None).await?;
    for r in rows {
        let Some(j) = &r.box_json else { continue };
        let b = parse_overlay_box(j)?;
        let ordinal = r.parent_ordinal.unwrap_or((1 << 40) + r.seq);
        crate::labels::insert_box(conn, version, r.frame_timestamp_us, ordinal, &b).await?;
    }
    let stats = crate::labels::stats_in_db(conn, version).await?;
    sqlx::query(
        "UPDATE label_versions SET edit_state = 'published', published_us = $1, published_by = $2, stats_json = $3 WHERE id = $4",
    )
    .bind(now_us)
    .bind(author.user_id)
    .bind(stats.to_string())
    .bind(version)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// A review item.
#[derive(Debug, Clone, Serialize)]
pub struct Review {
    pub timestamp_us: Option<i64>,
    pub track_id: Option<String>,
    pub state: ReviewState,
    pub user: String,
    pub updated_us: i64,
    pub comment: Option<String>,
}

/// Sets (or, with `unreviewed`, clears) the review of scan `ts` or track
/// `track_id` of `version`.
pub async fn set_review(
    conn: &mut DbConn,
    version: i64,
    target: ReviewTarget<'_>,
    state: ReviewState,
    comment: Option<&str>,
    author: &Author<'_>,
    now_us: i64,
) -> Result<Review> {
    version_facts(conn, version).await?;
    let (table, key_col) = match target {
        ReviewTarget::Scan(_) => ("scan_reviews", "frame_timestamp_us"),
        ReviewTarget::Track(_) => ("track_reviews", "track_id"),
    };
    let bind_key = |q: sqlx::query::Query<'static, sqlx::Any, sqlx::any::AnyArguments>| match target
    {
        ReviewTarget::Scan(ts) => q.bind(ts),
        ReviewTarget::Track(t) => q.bind(t.to_string()),
    };
    if state == ReviewState::Unreviewed {
        bind_key(
            sqlx::query(sqlx::AssertSqlSafe(format!(
                "DELETE FROM {table} WHERE label_version_id = $1 AND {key_col} = $2"
            )))
            .bind(version),
        )
        .execute(&mut *conn)
        .await?;
    } else {
        bind_key(sqlx::query(sqlx::AssertSqlSafe(format!(
            "INSERT INTO {table} (label_version_id, {key_col}, state, user_id, user_name, updated_us, comment) \
             VALUES ($1, $2, $3, $4, $5, $6, $7) ON CONFLICT (label_version_id, {key_col}) DO UPDATE SET state = excluded.state, \
             user_id = excluded.user_id, user_name = excluded.user_name, updated_us = excluded.updated_us, \
             comment = excluded.comment"
        ))).bind(version))
        .bind(state.as_str())
        .bind(author.user_id)
        .bind(author.name.to_string())
        .bind(now_us)
        .bind(comment.map(str::to_string))
        .execute(&mut *conn)
        .await?;
    }
    Ok(Review {
        timestamp_us: match target {
            ReviewTarget::Scan(ts) => Some(ts),
            _ => None,
        },
        track_id: match target {
            ReviewTarget::Track(t) => Some(t.to_string()),
            _ => None,
        },
        state,
        user: author.name.to_string(),
        updated_us: now_us,
        comment: comment.map(str::to_string),
    })
}

/// What a review is about.
#[derive(Debug, Clone, Copy)]
pub enum ReviewTarget<'a> {
    Scan(i64),
    Track(&'a str),
}

/// Counts of a version's scans by review state.
#[derive(Debug, Clone, Default, Serialize, PartialEq, Eq)]
pub struct ReviewSummary {
    pub accepted: i64,
    pub rejected: i64,
    pub needs_fix: i64,
    pub unreviewed: i64,
}

#[derive(FromRow)]
struct ReviewRow {
    ts: Option<i64>,
    track_id: Option<String>,
    state: String,
    user_name: String,
    updated_us: i64,
    comment: Option<String>,
}

/// Scan reviews (time order) or track reviews (id order) of `version`,
/// with the scan summary (`unreviewed` counts the version's scans with no
/// review).
pub async fn list_reviews(
    conn: &mut DbConn,
    version: i64,
    tracks: bool,
) -> Result<(Vec<Review>, ReviewSummary)> {
    let sql = if tracks {
        "SELECT NULL AS ts, track_id, state, user_name, updated_us, comment FROM track_reviews WHERE label_version_id = $1 ORDER BY track_id"
    } else {
        "SELECT frame_timestamp_us AS ts, NULL AS track_id, state, user_name, updated_us, comment FROM scan_reviews \
         WHERE label_version_id = $1 ORDER BY frame_timestamp_us"
    };
    let rows: Vec<ReviewRow> = sqlx::query_as(sql)
        .bind(version)
        .fetch_all(&mut *conn)
        .await?;
    let items: Vec<Review> = rows
        .into_iter()
        .map(|r| Review {
            timestamp_us: r.ts,
            track_id: r.track_id,
            state: ReviewState::parse(&r.state),
            user: r.user_name,
            updated_us: r.updated_us,
            comment: r.comment,
        })
        .collect();
    let (_, scans) = version_scans(conn, version, 0, 0).await?;
    let mut summary = ReviewSummary::default();
    let scan_reviews: Vec<ReviewState> = if tracks {
        sqlx::query_scalar::<_, String>(
            "SELECT state FROM scan_reviews WHERE label_version_id = $1",
        )
        .bind(version)
        .fetch_all(&mut *conn)
        .await?
        .iter()
        .map(|s| ReviewState::parse(s))
        .collect()
    } else {
        items.iter().map(|r| r.state).collect()
    };
    for s in &scan_reviews {
        match s {
            ReviewState::Accepted => summary.accepted += 1,
            ReviewState::Rejected => summary.rejected += 1,
            ReviewState::NeedsFix => summary.needs_fix += 1,
            ReviewState::Unreviewed => {}
        }
    }
    summary.unreviewed = (scans - scan_reviews.len() as i64).max(0);
    Ok((items, summary))
}

/// A comment anchored to a scan and a point.
#[derive(Debug, Clone, Serialize)]
pub struct Comment {
    pub comment_id: i64,
    pub timestamp_us: i64,
    pub x: f64,
    pub y: f64,
    pub box_id: Option<String>,
    pub text: String,
    pub user: String,
    pub created_us: i64,
}

/// Adds a comment to scan `ts` of `version` at `(x, y)`.
#[allow(clippy::too_many_arguments)]
pub async fn add_comment(
    conn: &mut DbConn,
    version: i64,
    ts: i64,
    (x, y): (f64, f64),
    box_id: Option<&str>,
    text: &str,
    author: &Author<'_>,
    now_us: i64,
) -> Result<Comment> {
    version_facts(conn, version).await?;
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO review_comments (label_version_id, frame_timestamp_us, x, y, box_id, text, user_id, user_name, created_us) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) RETURNING id",
    )
    .bind(version)
    .bind(ts)
    .bind(x)
    .bind(y)
    .bind(box_id)
    .bind(text)
    .bind(author.user_id)
    .bind(author.name)
    .bind(now_us)
    .fetch_one(&mut *conn)
    .await?;
    Ok(Comment {
        comment_id: id,
        timestamp_us: ts,
        x,
        y,
        box_id: box_id.map(str::to_string),
        text: text.to_string(),
        user: author.name.to_string(),
        created_us: now_us,
    })
}

#[derive(FromRow)]
struct CommentRow {
    id: i64,
    frame_timestamp_us: i64,
    x: f64,
    y: f64,
    box_id: Option<String>,
    text: String,
    user_name: String,
    created_us: i64,
}

/// Comments of `version` (of one scan when `ts` is given), oldest first.
pub async fn list_comments(
    conn: &mut DbConn,
    version: i64,
    ts: Option<i64>,
) -> Result<Vec<Comment>> {
    let rows: Vec<CommentRow> = sqlx::query_as(
        "SELECT id, frame_timestamp_us, x, y, box_id, text, user_name, created_us FROM review_comments \
         WHERE label_version_id = $1 AND ($2 IS NULL OR frame_timestamp_us = $2) ORDER BY id",
    )
    .bind(version)
    .bind(ts)
    .fetch_all(&mut *conn)
    .await?;
    Ok(rows
        .into_iter()
        .map(|r| Comment {
            comment_id: r.id,
            timestamp_us: r.frame_timestamp_us,
            x: r.x,
            y: r.y,
            box_id: r.box_id,
            text: r.text,
            user: r.user_name,
            created_us: r.created_us,
        })
        .collect())
}
