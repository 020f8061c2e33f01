//! The deployment files must agree with the code, which is the source of truth:
//! ports, probe paths and `EMS_*` variable names. Every YAML file must parse.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use clap::CommandFactory;

fn deploy_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy")
}

fn yaml_files() -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![deploy_dir()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if matches!(p.extension().and_then(|e| e.to_str()), Some("yaml" | "yml")) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// All documents of all YAML files.
fn documents() -> Vec<(PathBuf, serde_yaml::Value)> {
    let mut docs = Vec::new();
    for f in yaml_files() {
        let text = std::fs::read_to_string(&f).unwrap();
        for d in serde_yaml::Deserializer::from_str(&text) {
            let v = serde_yaml::Value::deserialize(d)
                .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            docs.push((f.clone(), v));
        }
    }
    docs
}

use serde::Deserialize as _;

/// The `EMS_*` variables the cloud's command line reads.
fn cloud_env_vars() -> BTreeSet<String> {
    ems_cloud::Args::command()
        .get_arguments()
        .filter_map(|a| a.get_env().map(|e| e.to_string_lossy().into_owned()))
        .collect()
}

fn cloud_port() -> u16 {
    ems_cloud::Config::default().bind.port()
}

fn find<'a>(
    docs: &'a [(PathBuf, serde_yaml::Value)],
    kind: &str,
    name: &str,
) -> &'a serde_yaml::Value {
    docs.iter()
        .map(|(_, d)| d)
        .find(|d| d["kind"].as_str() == Some(kind) && d["metadata"]["name"].as_str() == Some(name))
        .unwrap_or_else(|| panic!("no {kind} named {name} in deploy/"))
}

#[test]
fn every_yaml_file_parses() {
    let docs = documents();
    assert!(
        docs.len() >= 6,
        "expected the k8s manifests and compose file, found {} documents",
        docs.len()
    );
}

#[test]
fn cloud_deployment_matches_the_code() {
    let docs = documents();
    let dep = find(&docs, "Deployment", "ems-cloud");
    let c = &dep["spec"]["template"]["spec"]["containers"][0];
    let port = c["ports"][0]["containerPort"].as_u64().unwrap();
    assert_eq!(
        port,
        u64::from(cloud_port()),
        "containerPort vs Config::default().bind"
    );
    assert_eq!(
        c["readinessProbe"]["httpGet"]["path"].as_str(),
        Some("/readyz")
    );
    assert_eq!(
        c["livenessProbe"]["httpGet"]["path"].as_str(),
        Some("/healthz")
    );
    let known = cloud_env_vars();
    for e in c["env"].as_sequence().unwrap() {
        let name = e["name"].as_str().unwrap();
        assert!(
            known.contains(name),
            "deployment sets {name}, which ems-cloud does not read; it reads {known:?}"
        );
        if name == "EMS_BIND" {
            let v = e["value"].as_str().unwrap();
            assert!(
                v.ends_with(&format!(":{port}")),
                "EMS_BIND {v} vs containerPort {port}"
            );
        }
    }
    // Graceful termination must outlast the longest request.
    let grace = dep["spec"]["template"]["spec"]["terminationGracePeriodSeconds"]
        .as_u64()
        .unwrap();
    let timeout_ms = ems_cloud::Config::default().request_timeout_ms;
    assert!(
        grace * 1000 > timeout_ms,
        "grace {grace} s vs request timeout {timeout_ms} ms"
    );
    assert!(
        c["resources"]["requests"]["cpu"].as_str().is_some()
            && c["resources"]["limits"]["memory"].as_str().is_some()
    );
    // The Service, HPA and PDB point at it.
    let svc = find(&docs, "Service", "ems-cloud");
    let labels = &dep["spec"]["template"]["metadata"]["labels"];
    for (k, v) in svc["spec"]["selector"].as_mapping().unwrap() {
        assert_eq!(
            &labels[k], v,
            "Service selector does not match the pod labels"
        );
    }
    let target = &svc["spec"]["ports"][0]["targetPort"];
    assert!(target.as_str() == Some("http") || target.as_u64() == Some(port));
    let hpa = find(&docs, "HorizontalPodAutoscaler", "ems-cloud");
    assert_eq!(
        hpa["spec"]["scaleTargetRef"]["name"].as_str(),
        Some("ems-cloud")
    );
    let pdb = find(&docs, "PodDisruptionBudget", "ems-cloud");
    for (k, v) in pdb["spec"]["selector"]["matchLabels"].as_mapping().unwrap() {
        assert_eq!(&labels[k], v, "PDB selector does not match the pod labels");
    }
}

#[test]
fn cloud_dockerfile_matches_the_code() {
    let text = std::fs::read_to_string(deploy_dir().join("Dockerfile.cloud")).unwrap();
    let port = cloud_port();
    assert!(
        text.contains(&format!("EXPOSE {port}")),
        "Dockerfile.cloud must EXPOSE {port}"
    );
    // The binary checks itself (`ems-cloud healthcheck`: GET /healthz on EMS_BIND's port).
    assert!(
        text.contains("HEALTHCHECK")
            && text.contains(r#"["/usr/local/bin/ems-cloud", "healthcheck"]"#),
        "HEALTHCHECK must run `ems-cloud healthcheck`"
    );
    assert!(
        text.lines()
            .any(|l| l.trim_start().starts_with("USER ") && !l.contains("root")),
        "runs as non-root"
    );
    let known = cloud_env_vars();
    let env = dockerfile_env(&text);
    assert!(!env.is_empty());
    for (name, _) in &env {
        assert!(
            known.contains(name),
            "Dockerfile sets {name}, which ems-cloud does not read"
        );
    }
    // The embedded store lives in a volume the non-root user can write.
    let url = env
        .iter()
        .find(|(k, _)| k == "EMS_DATABASE_URL")
        .map(|(_, v)| v.clone())
        .expect("Dockerfile.cloud sets EMS_DATABASE_URL");
    let dir = url
        .strip_prefix("sqlite://")
        .and_then(|p| p.rsplit_once('/'))
        .map(|(d, _)| d.to_owned())
        .expect("a sqlite:// URL with a directory");
    assert!(
        text.contains(&format!("VOLUME {dir}")),
        "the store's directory {dir} must be a VOLUME"
    );
    assert!(
        text.contains(&format!("chown 10001:10001 /rootfs{dir}")),
        "the store's directory {dir} must belong to the runtime user"
    );
}

/// Variables that hold secrets: never a literal value in a manifest.
const SECRET_VARS: &[&str] = &[
    "EMS_FLEET_TOKENS",
    "EMS_ADMIN_TOKENS",
    "EMS_VIEWER_TOKENS",
    "EMS_TOKEN",
    "EMS_DATABASE_URL",
];

/// Each secret variable of `container` comes from a key of a Secret in `docs`.
fn assert_secrets_from_secret(
    docs: &[(PathBuf, serde_yaml::Value)],
    container: &serde_yaml::Value,
    what: &str,
) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    for e in container["env"].as_sequence().unwrap() {
        let name = e["name"].as_str().unwrap();
        if !SECRET_VARS.contains(&name) {
            continue;
        }
        assert!(
            e.get("value").is_none(),
            "{what} sets {name} as a literal: it must come from a Secret"
        );
        let r = &e["valueFrom"]["secretKeyRef"];
        let (secret, key) = (r["name"].as_str().unwrap(), r["key"].as_str().unwrap());
        let s = find(docs, "Secret", secret);
        assert!(
            s["stringData"].get(key).is_some() || s["data"].get(key).is_some(),
            "{what}: Secret {secret} has no key {key} for {name}"
        );
        seen.insert(name.to_owned());
    }
    seen
}

#[test]
fn tokens_and_the_database_url_come_from_a_secret() {
    let docs = documents();
    let dep = find(&docs, "Deployment", "ems-cloud");
    let c = &dep["spec"]["template"]["spec"]["containers"][0];
    let seen = assert_secrets_from_secret(&docs, c, "the ems-cloud Deployment");
    // Bound to every interface, the service starts only with tokens configured.
    assert!(
        seen.contains("EMS_FLEET_TOKENS") && seen.contains("EMS_ADMIN_TOKENS"),
        "the Deployment must configure fleet and admin tokens, found {seen:?}"
    );
    assert!(
        seen.contains("EMS_DATABASE_URL"),
        "replicas share a database"
    );
    let job = find(&docs, "Job", "ems-fleet");
    let jc = &job["spec"]["template"]["spec"]["containers"][0];
    let seen = assert_secrets_from_secret(&docs, jc, "the fleet Job");
    assert!(seen.contains("EMS_TOKEN"), "the fleet sends a token");
    let known = fleet_env_vars();
    assert!(known.contains("EMS_TOKEN") && known.contains("EMS_TOKEN_FILE"));
    let cloud = cloud_env_vars();
    for v in [
        "EMS_FLEET_TOKENS",
        "EMS_ADMIN_TOKENS",
        "EMS_VIEWER_TOKENS",
        "EMS_FLEET_TOKEN_FILE",
        "EMS_ADMIN_TOKEN_FILE",
        "EMS_VIEWER_TOKEN_FILE",
        "EMS_DATABASE_URL",
    ] {
        assert!(cloud.contains(v), "ems-cloud no longer reads {v}");
    }
}

#[test]
fn compose_passes_tokens_as_secrets() {
    let text = std::fs::read_to_string(deploy_dir().join("compose.yaml")).unwrap();
    let doc: serde_yaml::Value = serde_yaml::from_str(&text).unwrap();
    let declared = doc["secrets"].as_mapping().expect("top-level secrets");
    for (service, vars) in [
        (
            "ems-cloud",
            &["EMS_FLEET_TOKEN_FILE", "EMS_ADMIN_TOKEN_FILE"][..],
        ),
        ("fleet", &["EMS_TOKEN_FILE"][..]),
    ] {
        let svc = &doc["services"][service];
        let granted: Vec<&str> = svc["secrets"]
            .as_sequence()
            .unwrap_or_else(|| panic!("{service} is granted no secrets"))
            .iter()
            .filter_map(|s| s.as_str())
            .collect();
        for var in vars {
            let path = svc["environment"][*var]
                .as_str()
                .unwrap_or_else(|| panic!("{service} sets no {var}"));
            let name = path
                .strip_prefix("/run/secrets/")
                .unwrap_or_else(|| panic!("{service} {var} = {path}: not a compose secret"));
            assert!(granted.contains(&name), "{service} is not granted {name}");
            assert!(
                declared.contains_key(serde_yaml::Value::from(name)),
                "secret {name} is not declared"
            );
        }
        for secret in SECRET_VARS {
            assert!(
                svc["environment"].get(*secret).is_none() || *secret == "EMS_DATABASE_URL",
                "{service} sets {secret} as a plain value"
            );
        }
    }
}

/// The `EMS_*` variables `ems-bus fleet` reads.
fn fleet_env_vars() -> BTreeSet<String> {
    let cmd = ems_bus::cli::Cli::command();
    let fleet = cmd
        .find_subcommand("fleet")
        .expect("ems-bus has a fleet subcommand");
    fleet
        .get_arguments()
        .filter_map(|a| a.get_env().map(|e| e.to_string_lossy().into_owned()))
        .collect()
}

fn env_list(container: &serde_yaml::Value) -> Vec<(String, String)> {
    container["env"]
        .as_sequence()
        .map(|s| {
            s.iter()
                .map(|e| {
                    (
                        e["name"].as_str().unwrap().to_string(),
                        e["value"].as_str().unwrap_or_default().to_string(),
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

fn dockerfile_env(text: &str) -> Vec<(String, String)> {
    // ENV lines may continue with backslashes: join them first.
    let joined = text.replace("\\\n", " ");
    joined
        .lines()
        .filter_map(|l| l.trim_start().strip_prefix("ENV "))
        .flat_map(|rest| {
            rest.split_whitespace()
                .map(str::to_string)
                .collect::<Vec<_>>()
        })
        .filter_map(|kv| {
            kv.split_once('=')
                .map(|(k, v)| (k.to_string(), v.to_string()))
        })
        .collect()
}

#[test]
fn bus_dockerfile_matches_the_code() {
    let text = std::fs::read_to_string(deploy_dir().join("Dockerfile.bus")).unwrap();
    let known = fleet_env_vars();
    let env = dockerfile_env(&text);
    assert!(!env.is_empty());
    for (k, _) in &env {
        assert!(
            known.contains(k),
            "Dockerfile.bus sets {k}, which `ems-bus fleet` does not read; it reads {known:?}"
        );
    }
    let health = env
        .iter()
        .find(|(k, _)| k == "EMS_HEALTH_BIND")
        .map(|(_, v)| v.clone())
        .expect("EMS_HEALTH_BIND");
    let port = health.rsplit(':').next().unwrap();
    assert!(
        text.contains(&format!("EXPOSE {port}")),
        "EXPOSE must match EMS_HEALTH_BIND {health}"
    );
    // `ems-bus healthcheck` probes GET /healthz on the same EMS_HEALTH_BIND.
    assert!(
        text.contains(r#"["/usr/local/bin/ems-bus", "healthcheck"]"#),
        "HEALTHCHECK must run `ems-bus healthcheck`"
    );
    let cmd = ems_bus::cli::Cli::command();
    let check = cmd
        .find_subcommand("healthcheck")
        .expect("ems-bus has a healthcheck subcommand");
    assert!(
        check
            .get_arguments()
            .any(|a| a.get_env().is_some_and(|e| e == "EMS_HEALTH_BIND")),
        "ems-bus healthcheck reads EMS_HEALTH_BIND"
    );
    assert!(text
        .lines()
        .any(|l| l.trim_start().starts_with("USER ") && !l.contains("root")));
    assert!(text.contains("\"fleet\""), "the image runs the fleet");
}

#[test]
fn compose_wires_the_fleet_to_the_cloud() {
    let text = std::fs::read_to_string(deploy_dir().join("compose.yaml")).unwrap();
    let doc: serde_yaml::Value = serde_yaml::from_str(&text).unwrap();
    let cloud = &doc["services"]["ems-cloud"];
    let fleet = &doc["services"]["fleet"];
    let cloud_env = cloud_env_vars();
    for (k, _) in cloud["environment"].as_mapping().unwrap() {
        let k = k.as_str().unwrap();
        assert!(cloud_env.contains(k), "compose ems-cloud sets unknown {k}");
    }
    let fleet_env = fleet_env_vars();
    for (k, _) in fleet["environment"].as_mapping().unwrap() {
        let k = k.as_str().unwrap();
        assert!(fleet_env.contains(k), "compose fleet sets unknown {k}");
    }
    let port = cloud_port();
    let server = fleet["environment"]["EMS_SERVER"].as_str().unwrap();
    assert_eq!(server, format!("http://ems-cloud:{port}"));
    let probe = cloud["healthcheck"]["test"]
        .as_sequence()
        .unwrap()
        .last()
        .unwrap()
        .as_str()
        .unwrap();
    // `ems-cloud healthcheck` probes the port of the container's own EMS_BIND.
    let test: Vec<&str> = cloud["healthcheck"]["test"]
        .as_sequence()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(
        test.contains(&"healthcheck") && probe == "/readyz",
        "{test:?}"
    );
    let bind = cloud["environment"]["EMS_BIND"].as_str().unwrap();
    assert!(bind.ends_with(&format!(":{port}")), "{bind}");
}

#[test]
fn fleet_job_targets_the_service() {
    let docs = documents();
    let job = find(&docs, "Job", "ems-fleet");
    let c = &job["spec"]["template"]["spec"]["containers"][0];
    let known = fleet_env_vars();
    let env = env_list(c);
    for (k, _) in &env {
        assert!(
            known.contains(k),
            "fleet Job sets {k}, which `ems-bus fleet` does not read"
        );
    }
    let svc = find(&docs, "Service", "ems-cloud");
    let svc_port = svc["spec"]["ports"][0]["port"].as_u64().unwrap();
    let server = env
        .iter()
        .find(|(k, _)| k == "EMS_SERVER")
        .map(|(_, v)| v.clone())
        .unwrap();
    assert_eq!(server, format!("http://ems-cloud:{svc_port}"));
    // The routes ConfigMap is mounted where EMS_ROUTES_DIR points.
    let dep = find(&docs, "Deployment", "ems-cloud");
    let cc = &dep["spec"]["template"]["spec"]["containers"][0];
    let dir = env_list(cc)
        .into_iter()
        .find(|(k, _)| k == "EMS_ROUTES_DIR")
        .map(|(_, v)| v)
        .unwrap();
    let mounts = cc["volumeMounts"].as_sequence().unwrap();
    assert!(mounts
        .iter()
        .any(|m| m["mountPath"].as_str() == Some(dir.as_str())));
    find(&docs, "ConfigMap", "ems-routes");
}

/// The ingress keeps each route's plans on one pod: the plan path the code serves is hashed
/// consistently on the URI and routed to a Service over the cloud's pods; the rest goes round
/// robin to the cloud's Service.
#[test]
fn the_ingress_hashes_plans_on_the_route() {
    let docs = documents();
    assert!(
        ems_cloud::openapi_json().contains("\"/v1/routes/{id}/plan\""),
        "the code no longer serves the route's plan path"
    );
    let dep = find(&docs, "Deployment", "ems-cloud");
    let pod_labels = &dep["spec"]["template"]["metadata"]["labels"];
    let port_name = dep["spec"]["template"]["spec"]["containers"][0]["ports"][0]["name"]
        .as_str()
        .unwrap();

    let plans = find(&docs, "Ingress", "ems-cloud-plans");
    let notes = &plans["metadata"]["annotations"];
    assert_eq!(
        notes["nginx.ingress.kubernetes.io/upstream-hash-by"].as_str(),
        Some("$uri")
    );
    assert_eq!(
        notes["nginx.ingress.kubernetes.io/use-regex"].as_str(),
        Some("true")
    );
    let retry = notes["nginx.ingress.kubernetes.io/proxy-next-upstream"]
        .as_str()
        .unwrap();
    assert!(
        retry.contains("error") && retry.contains("non_idempotent"),
        "{retry}"
    );
    let path = &plans["spec"]["rules"][0]["http"]["paths"][0];
    // The regex is the path template with its one parameter as a path segment.
    assert_eq!(path["path"].as_str(), Some("/v1/routes/[^/]+/plan"));
    let backend = &path["backend"]["service"];
    let svc = find(&docs, "Service", backend["name"].as_str().unwrap());
    assert_eq!(&svc["spec"]["selector"], pod_labels);
    assert_eq!(
        svc["spec"]["ports"][0]["targetPort"].as_str(),
        Some(port_name)
    );

    let rest = find(&docs, "Ingress", "ems-cloud");
    let path = &rest["spec"]["rules"][0]["http"]["paths"][0];
    assert_eq!(path["path"].as_str(), Some("/"));
    assert_eq!(
        path["backend"]["service"]["name"].as_str(),
        Some("ems-cloud")
    );
    assert!(rest["metadata"]["annotations"]
        .get("nginx.ingress.kubernetes.io/upstream-hash-by")
        .is_none());
}

/// The instructions of a Dockerfile's `build` stage (its `FROM … AS build` line up to the next
/// `FROM`), comments and blank lines left out: what the layer cache keys on.
fn build_stage(file: &str) -> Vec<String> {
    let text = std::fs::read_to_string(deploy_dir().join(file)).unwrap();
    let mut lines = text
        .lines()
        .map(str::trim)
        .skip_while(|l| !(l.starts_with("FROM ") && l.ends_with(" AS build")));
    let from = lines
        .next()
        .unwrap_or_else(|| panic!("{file} has no `FROM … AS build` stage"));
    std::iter::once(from.to_string())
        .chain(
            lines
                .take_while(|l| !l.starts_with("FROM "))
                .filter(|l| !l.is_empty() && !l.starts_with('#'))
                .map(str::to_string),
        )
        .collect()
}

#[test]
fn cloud_and_bus_dockerfiles_share_their_build_stage() {
    // The second image's build takes the stage from the layer cache only when it is the same
    // instruction for instruction; one edited alone would compile the workspace twice (about
    // four more minutes of a fresh build on 2 cores, README "Deployment").
    let cloud = build_stage("Dockerfile.cloud");
    let bus = build_stage("Dockerfile.bus");
    assert_eq!(
        cloud, bus,
        "the build stages of Dockerfile.cloud and Dockerfile.bus differ"
    );
    let run = cloud.join("\n");
    assert!(
        run.contains("-p ems-cloud -p ems-bus"),
        "the shared build stage must build both binaries: {run}"
    );
}
