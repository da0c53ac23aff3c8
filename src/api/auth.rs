//! Who may use the REST API: bearer tokens of two roles, `read` (every GET)
//! and `operate` (also what starts and stops runs and sweeps), loaded from a
//! file (`--tokens FILE`) and kept only as SHA-256 hashes, compared in
//! constant time. A request names its token in `Authorization: Bearer …` or,
//! from the web page's sign-in form, in the `aic_token` cookie (`HttpOnly;
//! SameSite=Strict`), so the hosted viewer's recording URLs work in a
//! signed-in browser. Without a tokens file the API is open, as on loopback
//! by default; a token never reaches a log, an error or a run's files.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::{ApiError, AppState};

/// The cookie the sign-in form sets.
pub const COOKIE: &str = "aic_token";

/// The shortest token a file may hold: a guessable token is no lock.
pub const MIN_TOKEN_CHARS: usize = 16;

/// What a token allows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    /// Every GET: runs, sweeps, recordings, plants, the page.
    Read,
    /// Also what changes state: starting and stopping runs and sweeps.
    Operate,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Read => "read",
            Role::Operate => "operate",
        }
    }
}

/// Who a request is, as the middleware found it (an extension of every
/// request): the page shows its sign-in form to `Anonymous`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// No tokens file: everyone may do everything.
    Open,
    Signed(Role),
    Anonymous,
}

/// A tokens file that cannot be used, naming the file and line (never the token).
#[derive(Debug, thiserror::Error)]
pub enum TokensError {
    #[error("cannot read the tokens file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("tokens file {path}, line {line}: {reason}")]
    Line {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("tokens file {path} holds no token (each line: `read TOKEN` or `operate TOKEN`)")]
    Empty { path: PathBuf },
}

/// The tokens the API takes, as hashes.
pub struct Tokens {
    entries: Vec<([u8; 32], Role)>,
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (read, operate) = self.counts();
        write!(f, "Tokens {{ read: {read}, operate: {operate} }}")
    }
}

fn digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

/// A character a token may hold: what a cookie and a header carry unquoted.
fn token_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || "-._~+/=_".contains(c)
}

impl Tokens {
    /// Reads a tokens file: one `ROLE TOKEN` a line (`read` or `operate`),
    /// blank lines and `#` comments skipped.
    pub fn load(path: &Path) -> Result<Self, TokensError> {
        let text = std::fs::read_to_string(path).map_err(|source| TokensError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// [`Self::load`] of a file's text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, TokensError> {
        let mut entries: Vec<([u8; 32], Role)> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let bad = |reason: String| TokensError::Line {
                path: path.to_path_buf(),
                line: i + 1,
                reason,
            };
            let mut words = line.split_whitespace();
            let (Some(role), Some(token), None) = (words.next(), words.next(), words.next()) else {
                return Err(bad(
                    "expected `ROLE TOKEN` (ROLE `read` or `operate`), two words".into(),
                ));
            };
            let role = match role {
                "read" => Role::Read,
                "operate" => Role::Operate,
                other => {
                    return Err(bad(format!(
                        "unknown role `{}` (known: read, operate)",
                        other.chars().take(20).collect::<String>()
                    )))
                }
            };
            if token.chars().count() < MIN_TOKEN_CHARS {
                return Err(bad(format!(
                    "a token of {} characters; at least {MIN_TOKEN_CHARS}",
                    token.chars().count()
                )));
            }
            if !token.chars().all(token_char) {
                return Err(bad(
                    "a token may hold letters, digits and `-._~+/=_` only".into()
                ));
            }
            let hash = digest(token);
            if entries.iter().any(|(h, _)| *h == hash) {
                return Err(bad("this token is on an earlier line too".into()));
            }
            entries.push((hash, role));
        }
        if entries.is_empty() {
            return Err(TokensError::Empty {
                path: path.to_path_buf(),
            });
        }
        Ok(Self { entries })
    }

    /// How many `read` and `operate` tokens there are.
    pub fn counts(&self) -> (usize, usize) {
        let operate = self
            .entries
            .iter()
            .filter(|(_, r)| *r == Role::Operate)
            .count();
        (self.entries.len() - operate, operate)
    }

    /// The role of `token`, if it is one: every hash is compared, in
    /// constant time, whichever matches.
    pub fn role_of(&self, token: &str) -> Option<Role> {
        let hash = digest(token);
        let mut found = None;
        for (h, role) in &self.entries {
            if bool::from(h.ct_eq(&hash)) {
                found = Some(*role);
            }
        }
        found
    }
}

/// Bytes of randomness in a token [`fresh_tokens_file`] makes (192 bits).
pub const FRESH_TOKEN_BYTES: usize = 24;

/// The text of a tokens file with `read` and `operate` fresh tokens, each
/// [`FRESH_TOKEN_BYTES`] from the operating system's random source, in hex.
pub fn fresh_tokens_file(read: usize, operate: usize) -> Result<String, getrandom::Error> {
    let mut text = String::new();
    for role in
        std::iter::repeat_n(Role::Operate, operate).chain(std::iter::repeat_n(Role::Read, read))
    {
        let mut bytes = [0u8; FRESH_TOKEN_BYTES];
        getrandom::fill(&mut bytes)?;
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        text += &format!("{} {hex}\n", role.name());
    }
    Ok(text)
}

/// The token a request presents: the bearer token, else the sign-in cookie.
pub fn presented(headers: &HeaderMap) -> Option<&str> {
    if let Some(value) = headers.get(header::AUTHORIZATION) {
        let value = value.to_str().ok()?;
        let (scheme, token) = value.split_once(' ')?;
        return scheme.eq_ignore_ascii_case("bearer").then(|| token.trim());
    }
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(name, _)| *name == COOKIE)
        .map(|(_, value)| value)
}

/// The role a request needs: `None` for what anyone may reach (the health
/// check, the API's description, the page's sign-in form and the viewer's
/// own files, none of which show a run).
pub fn needed(method: &Method, path: &str) -> Option<Role> {
    let public = matches!(
        path,
        "/healthz" | "/openapi.json" | "/" | "/ui/signin" | "/ui/signout" | "/viewer"
    ) || path.starts_with("/viewer/");
    if public {
        return None;
    }
    match *method {
        Method::GET | Method::HEAD | Method::OPTIONS => Some(Role::Read),
        _ => Some(Role::Operate),
    }
}

/// The middleware: a request without a valid token where one is needed is
/// 401 (with `WWW-Authenticate`), a `read` token where `operate` is needed
/// 403; each request carries its [`Access`].
pub async fn require(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    let token = presented(req.headers());
    let gave_token = token.is_some();
    let access = match &state.tokens {
        None => Access::Open,
        Some(tokens) => match token.and_then(|t| tokens.role_of(t)) {
            Some(role) => Access::Signed(role),
            None => Access::Anonymous,
        },
    };
    if let Some(needed) = needed(req.method(), req.uri().path()) {
        match access {
            Access::Open => {}
            Access::Signed(role) if role >= needed => {}
            Access::Signed(role) => {
                return ApiError::Forbidden(format!(
                    "a `{}` token may not {} {}: it takes an `{}` token",
                    role.name(),
                    req.method(),
                    req.uri().path(),
                    needed.name()
                ))
                .into_response()
            }
            Access::Anonymous => {
                let detail = match gave_token {
                    true => "the token given is not one of this API's",
                    false => "this API takes a token: `Authorization: Bearer TOKEN`",
                };
                return ApiError::Unauthorized(detail.into()).into_response();
            }
        }
    }
    req.extensions_mut().insert(access);
    next.run(req).await
}

/// The tokens of `--tokens FILE`, when given.
pub fn load_tokens(path: Option<&Path>) -> Result<Option<Arc<Tokens>>, TokensError> {
    path.map(|p| Tokens::load(p).map(Arc::new)).transpose()
}

#[cfg(test)]
mod tests {
    use super::*;

    const READ: &str = "read-token-0123456789";
    const OPERATE: &str = "operate-token-0123456789";

    fn tokens() -> Tokens {
        Tokens::parse(
            &format!("# lab tokens\n\nread {READ}\n  operate   {OPERATE}  \n"),
            Path::new("t"),
        )
        .unwrap()
    }

    #[test]
    fn a_token_has_its_role_and_nothing_else_has_one() {
        let t = tokens();
        assert_eq!(t.counts(), (1, 1));
        assert_eq!(t.role_of(READ), Some(Role::Read));
        assert_eq!(t.role_of(OPERATE), Some(Role::Operate));
        assert_eq!(t.role_of(""), None);
        assert_eq!(t.role_of(&READ[..READ.len() - 1]), None);
        assert_eq!(t.role_of(&format!("{READ}x")), None);
        assert!(!format!("{t:?}").contains(READ), "no token in Debug");
    }

    #[test]
    fn a_bad_line_is_named_and_its_token_is_not_quoted() {
        let err = |text: &str| {
            Tokens::parse(text, Path::new("lab.tokens"))
                .unwrap_err()
                .to_string()
        };
        let short = err("read abc\n");
        assert!(
            short.contains("lab.tokens, line 1") && short.contains("at least 16"),
            "{short}"
        );
        assert!(!short.contains("abc"), "{short}");
        let role = err(&format!("\nwrite {READ}\n"));
        assert!(
            role.contains("line 2") && role.contains("unknown role `write`"),
            "{role}"
        );
        assert!(!role.contains(READ), "{role}");
        assert!(err(&format!("read {READ} extra")).contains("two words"));
        assert!(err("read tok;en-0123456789abc").contains("letters, digits"));
        assert!(err(&format!("read {READ}\noperate {READ}"))
            .contains("line 2: this token is on an earlier line"));
        assert!(err("# nothing\n").contains("holds no token"));
    }

    #[test]
    fn a_fresh_tokens_file_reads_back_with_its_roles_and_new_tokens() {
        let text = fresh_tokens_file(2, 1).unwrap();
        let tokens = Tokens::parse(&text, Path::new("fresh")).unwrap();
        assert_eq!(tokens.counts(), (2, 1));
        let lines: Vec<&str> = text.lines().collect();
        assert!(
            lines[0].starts_with("operate ") && lines[1].starts_with("read "),
            "{text}"
        );
        assert_eq!(lines[0].len(), "operate ".len() + 2 * FRESH_TOKEN_BYTES);
        let other = fresh_tokens_file(2, 1).unwrap();
        assert!(
            text.lines()
                .all(|l| !other.contains(l.split(' ').nth(1).unwrap())),
            "fresh each time"
        );
    }

    #[test]
    fn a_request_presents_its_bearer_token_or_its_cookie() {
        let mut h = HeaderMap::new();
        assert_eq!(presented(&h), None);
        h.insert(
            header::COOKIE,
            format!("theme=dark; {COOKIE}={READ}").parse().unwrap(),
        );
        assert_eq!(presented(&h), Some(READ));
        h.insert(
            header::AUTHORIZATION,
            format!("Bearer {OPERATE}").parse().unwrap(),
        );
        assert_eq!(presented(&h), Some(OPERATE), "the header wins");
        h.insert(header::AUTHORIZATION, "Basic abc".parse().unwrap());
        assert_eq!(
            presented(&h),
            None,
            "a header of another scheme is no token"
        );
    }

    #[test]
    fn reading_needs_read_changing_needs_operate_and_the_door_is_public() {
        assert_eq!(needed(&Method::GET, "/runs"), Some(Role::Read));
        assert_eq!(
            needed(&Method::GET, "/runs/r-1/recording.rrd"),
            Some(Role::Read)
        );
        assert_eq!(needed(&Method::POST, "/runs"), Some(Role::Operate));
        assert_eq!(
            needed(&Method::POST, "/ui/runs/r-1/stop"),
            Some(Role::Operate)
        );
        assert_eq!(needed(&Method::DELETE, "/nowhere"), Some(Role::Operate));
        for public in [
            "/healthz",
            "/openapi.json",
            "/",
            "/ui/signin",
            "/viewer/",
            "/viewer/re_viewer_bg.wasm",
        ] {
            assert_eq!(needed(&Method::GET, public), None, "{public}");
        }
    }
}
