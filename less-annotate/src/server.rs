//! The HTTP face of a [`Session`]: the page, its script, and a small JSON and binary API.
//!
//! Routes (every one behind the token when the server has one):
//! - `GET /`, `GET /app.js`: the page, embedded in the binary (no CDN: the tool works offline);
//! - `GET /api/session`: the sequence, the label space's classes with their palette, the sub-sequences with
//!   their clicks, the annotation time, where to resume;
//! - `GET /api/sub/{j}`: sub-sequence j's scans and effective clicks (it is prepared on first use, and the
//!   next one is prepared in the background);
//! - `GET /api/sub/{j}/points`: its points and components as one binary buffer ([`Part::points_buffer`]);
//! - `POST /api/sub/{j}/click` (`{scan, point, class}`) and `POST /api/sub/{j}/undo`: answered only once the
//!   log is synced to disk.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use axum::body::Bytes;
use axum::extract::{Path as UrlPath, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use less_core::campaign::CampaignConfig;
use less_core::dataset::Sequence;
use less_core::LabelSpace;
use serde::Serialize;
use tokio::sync::OnceCell;

use crate::session::{AnnotateError, ClickRequest, Part, Session, ShownClick};

const INDEX_HTML: &str = include_str!("page/index.html");
const APP_JS: &str = include_str!("page/app.js");

/// The header a script sends the token in (a page opened with `?token=` sends it on every request).
pub const TOKEN_HEADER: &str = "x-less-token";

/// How many prepared sub-sequences stay in memory (the shown one, the one before and the one after).
const KEEP_PARTS: usize = 3;

pub(crate) struct App {
    session: Mutex<Session>,
    seq: Sequence,
    space: LabelSpace,
    campaign: CampaignConfig,
    parts: Mutex<HashMap<usize, Arc<OnceCell<Arc<Part>>>>>,
    token: Option<String>,
}

impl App {
    pub(crate) fn new(session: Session, token: Option<String>) -> Arc<App> {
        let (seq, space, campaign) = (session.seq.clone(), session.space, session.campaign.clone());
        Arc::new(App { session: Mutex::new(session), seq, space, campaign, parts: Mutex::new(HashMap::new()), token })
    }

    /// Sub-sequence `j`, prepared once however many requests ask for it at the same time. Preparing a new one
    /// forgets those far from it; a freshly prepared one gets its label files rewritten from the log.
    async fn part(self: &Arc<Self>, j: usize) -> Result<Arc<Part>, AnnotateError> {
        let scans = self.session.lock().expect("session lock").scans_of(j)?;
        let cell = {
            let mut parts = self.parts.lock().expect("parts lock");
            if !parts.contains_key(&j) && parts.len() >= KEEP_PARTS {
                let mut far: Vec<usize> = parts.keys().copied().collect();
                far.sort_by_key(|&k| std::cmp::Reverse(k.abs_diff(j)));
                for k in far.into_iter().take(parts.len() + 1 - KEEP_PARTS) {
                    parts.remove(&k);
                }
            }
            parts.entry(j).or_default().clone()
        };
        let app = self.clone();
        let part = cell
            .get_or_try_init(|| async move {
                let (seq, space, campaign) = (app.seq.clone(), app.space, app.campaign.clone());
                let part = tokio::task::spawn_blocking(move || Part::prepare(&seq, space, &campaign, j, scans))
                    .await
                    .map_err(|e| AnnotateError::Refused(format!("preparing sub-sequence {j} failed: {e}")))??;
                app.session.lock().expect("session lock").write_labels(&part)?;
                Ok::<_, AnnotateError>(Arc::new(part))
            })
            .await?;
        Ok(part.clone())
    }

    /// Where the page starts: the sub-sequence clicked last.
    pub(crate) fn resume_at(&self) -> usize {
        self.session.lock().expect("session lock").resume_at()
    }

    /// Prepares sub-sequence `j` in the background, if it exists, so that "next" is quick.
    pub(crate) fn prefetch(self: &Arc<Self>, j: usize) {
        if j < self.session.lock().expect("session lock").parts.len() {
            let app = self.clone();
            tokio::spawn(async move {
                let _ = app.part(j).await;
            });
        }
    }
}

pub(crate) fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(index))
        .route("/app.js", get(|| async { ([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], APP_JS) }))
        .route("/api/session", get(session))
        .route("/api/sub/{j}", get(sub))
        .route("/api/sub/{j}/points", get(points))
        .route("/api/sub/{j}/click", post(click))
        .route("/api/sub/{j}/undo", post(undo))
        .layer(middleware::from_fn_with_state(app.clone(), guard))
        .with_state(app)
}

/// The query's `token` value, if any.
fn query_token(req: &Request) -> Option<&str> {
    req.uri().query()?.split('&').find_map(|kv| kv.strip_prefix("token="))
}

/// Without the token (when the server has one) nothing is served.
async fn guard(State(app): State<Arc<App>>, req: Request, next: Next) -> Response {
    if let Some(token) = &app.token {
        let header = req.headers().get(TOKEN_HEADER).and_then(|v| v.to_str().ok());
        if header != Some(token.as_str()) && query_token(&req) != Some(token.as_str()) {
            return (
                StatusCode::UNAUTHORIZED,
                "this server needs the token it printed at start: open the address it printed",
            )
                .into_response();
        }
    }
    let mut res = next.run(req).await;
    res.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    res
}

async fn index(req: Request) -> impl IntoResponse {
    // The script is asked for with the page's own query, so a token in the address reaches it too.
    let query = req.uri().query().map(|q| format!("?{q}")).unwrap_or_default();
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX_HTML.replace("app.js", &format!("app.js{query}")))
}

struct Failure(AnnotateError);

impl From<AnnotateError> for Failure {
    fn from(e: AnnotateError) -> Self {
        Failure(e)
    }
}

impl IntoResponse for Failure {
    fn into_response(self) -> Response {
        let status = match self.0 {
            AnnotateError::Refused(_) => StatusCode::BAD_REQUEST,
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        };
        (status, self.0.to_string()).into_response()
    }
}

#[derive(Serialize)]
struct ClassInfo {
    id: u8,
    name: &'static str,
    rgb: [u8; 3],
}

#[derive(Serialize)]
struct SessionInfo {
    sequence: String,
    label_space: LabelSpace,
    labels: String,
    classes: Vec<ClassInfo>,
    subsequences: Vec<crate::session::PartSummary>,
    clicks: usize,
    time_ms: u64,
    resume: usize,
    warning: Option<String>,
}

async fn session(State(app): State<Arc<App>>) -> Json<SessionInfo> {
    let s = app.session.lock().expect("session lock");
    let classes = (1..=s.space.num_classes() as u8)
        .map(|id| ClassInfo { id, name: s.space.class_name(id), rgb: s.space.rgb(id) })
        .collect();
    let subsequences = s.summary();
    Json(SessionInfo {
        sequence: s.seq.id.clone(),
        label_space: s.space,
        labels: s.out().display().to_string(),
        classes,
        clicks: subsequences.iter().map(|p| p.clicks).sum(),
        subsequences,
        time_ms: s.time_ms(),
        resume: s.resume_at(),
        warning: s.warning.clone(),
    })
}

#[derive(Serialize)]
struct SubInfo {
    index: usize,
    scans: Vec<usize>,
    /// `scans + 1` offsets of each scan's points in the fused cloud.
    scan_offsets: Vec<usize>,
    points: usize,
    components: usize,
    ground_components: usize,
    clicks: Vec<ShownClick>,
    prepare_s: f64,
}

async fn sub(State(app): State<Arc<App>>, UrlPath(j): UrlPath<usize>) -> Result<Json<SubInfo>, Failure> {
    let part = app.part(j).await?;
    app.prefetch(j + 1);
    let clicks = app.session.lock().expect("session lock").shown(&part)?;
    Ok(Json(SubInfo {
        index: j,
        scans: part.cloud.scan_ids.clone(),
        scan_offsets: part.cloud.scan_offsets.clone(),
        points: part.cloud.len(),
        components: part.components.len(),
        ground_components: part.components.n_ground(),
        clicks,
        prepare_s: part.seconds,
    }))
}

async fn points(State(app): State<Arc<App>>, UrlPath(j): UrlPath<usize>) -> Result<Response, Failure> {
    let part = app.part(j).await?;
    let body = Bytes::from(part.points_buffer());
    Ok(([(header::CONTENT_TYPE, "application/octet-stream")], body).into_response())
}

#[derive(Serialize)]
struct Saved {
    saved: bool,
    record: Option<less_core::dataset::clicks::ClickRecord>,
    clicks: Vec<ShownClick>,
    time_ms: u64,
}

async fn click(
    State(app): State<Arc<App>>,
    UrlPath(j): UrlPath<usize>,
    Json(req): Json<ClickRequest>,
) -> Result<Json<Saved>, Failure> {
    let part = app.part(j).await?;
    let app2 = app.clone();
    // The log's sync and the label files are blocking work: off the async workers.
    let saved = tokio::task::spawn_blocking(move || -> Result<Saved, AnnotateError> {
        let mut s = app2.session.lock().expect("session lock");
        let record = s.click(&part, &req)?;
        Ok(Saved { saved: true, record: Some(record), clicks: s.shown(&part)?, time_ms: s.time_ms() })
    })
    .await
    .map_err(|e| AnnotateError::Refused(format!("saving the click failed: {e}")))??;
    Ok(Json(saved))
}

async fn undo(State(app): State<Arc<App>>, UrlPath(j): UrlPath<usize>) -> Result<Json<Saved>, Failure> {
    let part = app.part(j).await?;
    let app2 = app.clone();
    let saved = tokio::task::spawn_blocking(move || -> Result<Saved, AnnotateError> {
        let mut s = app2.session.lock().expect("session lock");
        let record = s.undo(&part)?;
        Ok(Saved { saved: true, record, clicks: s.shown(&part)?, time_ms: s.time_ms() })
    })
    .await
    .map_err(|e| AnnotateError::Refused(format!("saving the undo failed: {e}")))??;
    Ok(Json(saved))
}
