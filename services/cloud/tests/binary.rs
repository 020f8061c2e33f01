//! The `ems-cloud` binary as an operator starts it: with no arguments (settings from the
//! environment only) it creates its embedded store under the working directory, writes plain
//! log lines on stderr (no ANSI colour: stderr is a pipe here) that carry each request's id
//! and never a token, refuses a token in the URL, and exits 0 on SIGTERM.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const TOKEN: &str = "binary-test-fleet-token-5f0c2a";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_no_arguments_it_creates_its_store_and_logs_plain_lines_with_request_ids() {
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_ems-cloud"))
        .current_dir(dir.path())
        // The test environment's EMS_* settings must not leak in.
        .env_remove("EMS_DATA_DIR")
        .env_remove("EMS_DATABASE_URL")
        .env_remove("EMS_LOG_FORMAT")
        .env("EMS_BIND", "127.0.0.1:0")
        .env("EMS_PLF_KIND", "average")
        .env("EMS_SOC_SC_POINTS", "111")
        .env("EMS_CONTROL_LEVELS", "41")
        .env("EMS_FLEET_TOKENS", TOKEN)
        // Everything the service and its libraries log, to be sure none of it holds the token.
        .env("RUST_LOG", "debug")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("ems-cloud starts");
    let lines = Arc::new(Mutex::new(Vec::<String>::new()));
    let (tx, rx) = std::sync::mpsc::channel();
    {
        let stderr = child.stderr.take().unwrap();
        let lines = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if line.contains("ems-cloud listening") {
                    let addr = line
                        .split_whitespace()
                        .find_map(|w| w.strip_prefix("addr="))
                        .unwrap_or_default()
                        .to_owned();
                    let _ = tx.send(addr);
                }
                lines.lock().unwrap().push(line);
            }
        });
    }
    let addr = rx
        .recv_timeout(Duration::from_secs(120))
        .expect("ems-cloud logs its address");
    let url = |path: &str| format!("http://{addr}{path}");
    let client = reqwest::Client::new();
    let t0 = Instant::now();
    while !client
        .get(url("/readyz"))
        .send()
        .await
        .is_ok_and(|r| r.status() == 200)
    {
        assert!(t0.elapsed() < Duration::from_secs(120), "never ready");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(
        dir.path().join("ems-state/ems.db").is_file(),
        "the default store sqlite://ems-state/ems.db is created on first start"
    );
    let r = client
        .get(url("/v1/routes"))
        .bearer_auth(TOKEN)
        .header("x-request-id", "req-binary-test-42")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["x-request-id"], "req-binary-test-42");
    // A token is only ever a header: in the URL it is not looked at.
    for query in ["access_token", "token"] {
        let r = client
            .get(url(&format!("/v1/routes?{query}={TOKEN}")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 401, "?{query}=");
    }

    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let t0 = Instant::now();
    let exit = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no exit after SIGTERM"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(exit.success(), "SIGTERM ends with exit 0: {exit:?}");
    // The reader thread sees EOF once the process is gone; give it a bounded moment.
    let t0 = Instant::now();
    while !lines
        .lock()
        .unwrap()
        .iter()
        .any(|l| l.contains("ems-cloud stopped"))
    {
        assert!(t0.elapsed() < Duration::from_secs(30), "no final log line");
        std::thread::sleep(Duration::from_millis(20));
    }
    let log = lines.lock().unwrap().join("\n");
    assert!(!log.contains('\u{1b}'), "ANSI escapes on a pipe:\n{log}");
    assert!(!log.contains(TOKEN), "the token was logged:\n{log}");
    assert!(
        log.lines()
            .any(|l| l.contains("req-binary-test-42") && l.contains("status=200")),
        "no answer line with the request id:\n{log}"
    );
}
