//! The Rerun web viewer, hosted by the service itself: `GET /viewer/` serves
//! the viewer that ships inside the `re_web_viewer_server` crate (its Wasm is
//! in the published crate, so nothing is built or fetched), and
//! `GET /runs/{id}/view` / `GET /sweeps/{id}/view` open it on a recording.
//!
//! Live runs need no second port: `GET /runs/{id}/recording.rrd` streams the
//! recording *as it is written* — the recorder writes `recording.rrd.part`
//! and renames it when complete — so the body follows the file until the
//! rename says it is whole, and the viewer decodes it as it arrives. A
//! finished recording is the same URL, served at once. Everything is on the
//! REST API's own address (loopback by default) and origin, so no CORS.
//!
//! The dashboard is each recording's default blueprint, so the viewer opens
//! with it; `persist=0` keeps a blueprint the user changed in one tab from
//! overriding the recording's next time.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use axum::body::Body;
use axum::extract::State;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{Html, IntoResponse, Redirect, Response};
use re_web_viewer_server::WebViewerData;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use super::{check_id, page, run_view, ApiError, ApiPath, AppState};
use crate::registry::RunDir;
use crate::sweeps::SweepDir;

/// How often a live recording is checked for new bytes.
const TAIL_POLL: Duration = Duration::from_millis(100);
/// How long a run that has not opened its recording yet is waited for.
const FIRST_BYTES_WAIT: Duration = Duration::from_secs(10);
/// How long a recording may stay unrenamed once its run has ended (the
/// recorder closes and renames it right after the last step): past this it
/// is taken as cut short, and the stream ends with what was written.
const FINISH_GRACE: Duration = Duration::from_secs(10);
/// Bytes buffered between the file and the connection.
const TAIL_CHUNK: usize = 64 * 1024;

fn viewer_files() -> Result<&'static WebViewerData, ApiError> {
    static FILES: OnceLock<Result<WebViewerData, String>> = OnceLock::new();
    FILES
        .get_or_init(|| WebViewerData::load(None).map_err(|e| e.to_string()))
        .as_ref()
        .map_err(|why| ApiError::Internal(format!("the web viewer's files: {why}")))
}

/// `GET /viewer`: the viewer's files are relative to `/viewer/`.
pub async fn viewer_root() -> Redirect {
    Redirect::permanent("/viewer/")
}

/// `GET /viewer/` and `GET /viewer/{file}`: the viewer's own files.
pub async fn viewer_index() -> Result<Response, ApiError> {
    viewer_file_response("index.html")
}

pub async fn viewer_file(ApiPath(file): ApiPath<String>) -> Result<Response, ApiError> {
    viewer_file_response(&file)
}

fn viewer_file_response(file: &str) -> Result<Response, ApiError> {
    let files = viewer_files()?;
    let (mime, bytes): (&str, &'static [u8]) = match file {
        "index.html" => ("text/html; charset=utf-8", files.index_html()),
        "re_viewer.js" => ("text/javascript", files.viewer_js()),
        "re_viewer_bg.wasm" => ("application/wasm", files.viewer_wasm()),
        "sw.js" => ("text/javascript", files.sw_js()),
        "favicon.ico" => ("image/x-icon", files.favicon()),
        "apple-touch-icon.png" => ("image/png", files.apple_touch_icon()),
        _ => {
            return Err(ApiError::NotFound(format!(
                "the web viewer has no file `{file}`"
            )))
        }
    };
    Ok((
        [
            (header::CONTENT_TYPE, mime),
            // The files are those of the pinned crate: they change only with
            // the binary, and the page itself is small.
            (header::CACHE_CONTROL, "public, max-age=3600"),
        ],
        Body::from(bytes),
    )
        .into_response())
}

/// `GET /runs/{id}/view`: the viewer on the run's recording, live while the
/// run goes on; an HTML 404 for a run that does not exist.
pub async fn view_run(
    State(state): State<AppState>,
    headers: HeaderMap,
    ApiPath(id): ApiPath<String>,
) -> Response {
    let known = check_id(&id)
        .and_then(|()| run_view(&state, &id))
        .and_then(|_| Ok(RunDir::new(state.runs_dir()?, &id).recording_path()));
    let path = match known {
        Ok(path) => path,
        Err(e) => return html_error(e, &format!("No run `{id}`")),
    };
    let ended = {
        let (state, id) = (state.clone(), id.clone());
        move || {
            run_view(&state, &id)
                .map(|v| v.state.is_final())
                .unwrap_or(true)
        }
    };
    match recording_started(&format!("run `{id}`"), &path, ended).await {
        Ok(()) => open_viewer(&headers, &format!("/runs/{}/recording.rrd", page::seg(&id))),
        Err(e) => html_error(e, &format!("Run `{id}`")),
    }
}

/// `GET /sweeps/{id}/view`: the viewer on the sweep's recording.
pub async fn view_sweep(
    State(state): State<AppState>,
    headers: HeaderMap,
    ApiPath(id): ApiPath<String>,
) -> Response {
    let known = state
        .sweeps
        .get(&id)
        .ok_or_else(|| ApiError::NotFound(format!("no sweep `{id}`")))
        .and_then(|sweep| {
            Ok((
                sweep,
                SweepDir::new(state.runs_dir()?, &id).recording_path(),
            ))
        });
    let (sweep, path) = match known {
        Ok(known) => known,
        Err(e) => return html_error(e, &format!("No sweep `{id}`")),
    };
    let ended = move || sweep.view().state != crate::sweep::SweepState::Running;
    match recording_started(&format!("sweep `{id}`"), &path, ended).await {
        Ok(()) => open_viewer(
            &headers,
            &format!("/sweeps/{}/recording.rrd", page::seg(&id)),
        ),
        Err(e) => html_error(e, &format!("Sweep `{id}`")),
    }
}

/// Waits (up to [`FIRST_BYTES_WAIT`]) until the recording at `path` exists,
/// whole or being written: the viewer itself cannot say why a recording does
/// not load, so a view of one that is not there is refused here, saying so.
async fn recording_started(
    what: &str,
    path: &Path,
    ended: impl Fn() -> bool,
) -> Result<(), ApiError> {
    open_recording(what, path, ended).await.map(|_| ())
}

fn html_error(e: ApiError, title: &str) -> Response {
    let body = format!(
        "<h1>{}</h1><p class=\"error\">{}</p><p><a href=\"/\">Back to the page</a></p>",
        page::esc(title),
        page::esc(&e.to_string())
    );
    (e.status(), Html(page::page(title, &body))).into_response()
}

/// The viewer's address opening `recording` of this service. The viewer
/// wants an absolute URL ending in `.rrd`; the `Host` the browser used is
/// the address that reaches this service from where it runs.
fn open_viewer(headers: &HeaderMap, recording: &str) -> Response {
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .filter(|h| !h.is_empty() && !h.contains(['/', '?', '#', ' ']))
        .unwrap_or("127.0.0.1");
    let recording_url = format!("http://{host}{recording}");
    let query: String = form_urlencoded::Serializer::new(String::new())
        .append_pair("url", &recording_url)
        .append_pair("persist", "0")
        .append_pair("hide_welcome_screen", "")
        .finish();
    Redirect::to(&format!("/viewer/?{query}")).into_response()
}

/// `GET /runs/{id}/recording.rrd`: the recording, followed while it is
/// written.
pub async fn run_recording_rrd(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    check_id(&id)?;
    run_view(&state, &id)?;
    let path = RunDir::new(state.runs_dir()?, &id).recording_path();
    let runs_state = state.clone();
    let run_id = id.clone();
    let ended = move || {
        run_view(&runs_state, &run_id)
            .map(|v| v.state.is_final())
            .unwrap_or(true)
    };
    recording_response(&format!("run `{id}`"), &id, path, ended).await
}

/// `GET /sweeps/{id}/recording.rrd`: the sweep's recording, followed while
/// the sweep runs.
pub async fn sweep_recording_rrd(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    let sweep = state
        .sweeps
        .get(&id)
        .ok_or_else(|| ApiError::NotFound(format!("no sweep `{id}`")))?;
    let path = SweepDir::new(state.runs_dir()?, &id).recording_path();
    let ended = move || sweep.view().state != crate::sweep::SweepState::Running;
    recording_response(&format!("sweep `{id}`"), &id, path, ended).await
}

async fn recording_response(
    what: &str,
    id: &str,
    path: PathBuf,
    ended: impl Fn() -> bool + Send + 'static,
) -> Result<Response, ApiError> {
    let (file, live) = open_recording(what, &path, &ended).await?;
    let mut headers = HeaderMap::new();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/vnd.rerun.rrd"),
    );
    if let Ok(v) = HeaderValue::from_str(&format!("inline; filename=\"{id}.rrd\"")) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    if !live {
        if let Ok(meta) = file.metadata().await {
            headers.insert(header::CONTENT_LENGTH, meta.len().into());
        }
        let body = Body::from_stream(tokio_util::io::ReaderStream::new(file));
        return Ok((StatusCode::OK, headers, body).into_response());
    }
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    let (reader, writer) = tokio::io::duplex(TAIL_CHUNK);
    tokio::spawn(follow(file, path, writer, ended));
    let body = Body::from_stream(tokio_util::io::ReaderStream::new(reader));
    Ok((StatusCode::OK, headers, body).into_response())
}

/// The recording at `path`, and whether it is still being written
/// (`….rrd.part`); a run just started may not have opened it yet, so it is
/// waited for up to [`FIRST_BYTES_WAIT`] while the run goes on.
async fn open_recording(
    what: &str,
    path: &Path,
    ended: impl Fn() -> bool,
) -> Result<(tokio::fs::File, bool), ApiError> {
    let part = path.with_extension("rrd.part");
    let started = tokio::time::Instant::now();
    loop {
        if let Ok(file) = tokio::fs::File::open(path).await {
            return Ok((file, false));
        }
        if let Ok(file) = tokio::fs::File::open(&part).await {
            return Ok((file, true));
        }
        let over = ended();
        if over || started.elapsed() > FIRST_BYTES_WAIT {
            return Err(ApiError::NotFound(format!(
                "{what} has no recording{}",
                if over {
                    " (it was not recorded, or its recording could not be written)"
                } else {
                    " yet: it has not started writing one"
                }
            )));
        }
        tokio::time::sleep(TAIL_POLL).await;
    }
}

/// Copies a recording being written into `out` until it is complete: the
/// recorder renames `….rrd.part` to `path` once it has closed the file, so
/// after the rename what is left to read is the rest of the recording. The
/// copy also ends when the reader hangs up, or when the run ended without the
/// rename coming (a recorder that failed: what it wrote is still valid up to
/// its last whole message).
async fn follow(
    mut file: tokio::fs::File,
    path: PathBuf,
    mut out: tokio::io::DuplexStream,
    ended: impl Fn() -> bool,
) {
    let mut buf = vec![0u8; TAIL_CHUNK];
    let mut ended_at: Option<tokio::time::Instant> = None;
    // Seen renamed at an end of the file: the file is closed, so the reads
    // after that reach its true end.
    let mut renamed = false;
    loop {
        match file.read(&mut buf).await {
            Ok(0) if renamed => break,
            Ok(0) => {}
            Ok(n) => {
                if out.write_all(&buf[..n]).await.is_err() {
                    return;
                }
                continue;
            }
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "following a recording");
                return;
            }
        }
        if path.exists() {
            renamed = true;
            continue;
        }
        if ended() {
            let since = *ended_at.get_or_insert_with(tokio::time::Instant::now);
            if since.elapsed() > FINISH_GRACE {
                break;
            }
        }
        tokio::time::sleep(TAIL_POLL).await;
    }
    let _ = out.shutdown().await;
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn body_bytes(response: Response) -> Vec<u8> {
        let body = response.into_body();
        tokio::time::timeout(
            Duration::from_secs(30),
            axum::body::to_bytes(body, usize::MAX),
        )
        .await
        .expect("the stream ends")
        .unwrap()
        .to_vec()
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("aic-viewer-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("recording.rrd")
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_recording_being_written_is_followed_until_it_is_renamed() {
        let path = scratch("follow");
        let part = path.with_extension("rrd.part");
        std::fs::write(&part, b"first ").unwrap();
        let response = recording_response("run `t`", "t", path.clone(), || false)
            .await
            .unwrap();
        assert_eq!(response.headers()[header::CACHE_CONTROL], "no-store");
        assert!(response.headers().get(header::CONTENT_LENGTH).is_none());
        let writer = {
            let (part, path) = (part.clone(), path.clone());
            tokio::spawn(async move {
                use std::io::Write as _;
                for chunk in [&b"second "[..], b"third"] {
                    tokio::time::sleep(Duration::from_millis(300)).await;
                    let mut f = std::fs::OpenOptions::new()
                        .append(true)
                        .open(&part)
                        .unwrap();
                    f.write_all(chunk).unwrap();
                }
                std::fs::rename(&part, &path).unwrap();
            })
        };
        assert_eq!(body_bytes(response).await, b"first second third");
        writer.await.unwrap();
        // Once complete it is served at once, with its length.
        let response = recording_response("run `t`", "t", path.clone(), || true)
            .await
            .unwrap();
        assert_eq!(response.headers()[header::CONTENT_LENGTH], "18");
        assert_eq!(body_bytes(response).await, b"first second third");
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn no_recording_is_a_404_that_says_why() {
        let path = scratch("missing");
        let err = recording_response("run `t`", "t", path.clone(), || true)
            .await
            .unwrap_err();
        assert_eq!(err.status(), StatusCode::NOT_FOUND);
        assert_eq!(
            err.to_string(),
            "run `t` has no recording (it was not recorded, or its recording could not be written)"
        );
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }
}
