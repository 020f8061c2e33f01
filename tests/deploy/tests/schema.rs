//! A strict schema check of the Kubernetes kinds podman cannot run (tests/container runs the
//! Deployment, Service port and ConfigMap on podman): the HorizontalPodAutoscaler
//! (autoscaling/v2) and the PodDisruptionBudget (policy/v1). Each is read into typed structs
//! that mirror the API's fields and refuse unknown ones (a misspelt or misplaced field is
//! silently ignored by a lenient reader, and by some clusters), then checked against the
//! API's value rules and against the Deployment they govern.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

fn k8s(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../deploy/k8s")
        .join(file)
}

fn read<T: for<'de> Deserialize<'de>>(file: &str) -> T {
    let text = std::fs::read_to_string(k8s(file)).unwrap();
    serde_yaml::from_str(&text).unwrap_or_else(|e| panic!("{file}: {e}"))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct ObjectMeta {
    name: String,
    #[serde(default)]
    namespace: Option<String>,
    #[serde(default)]
    labels: BTreeMap<String, String>,
    #[serde(default)]
    annotations: BTreeMap<String, String>,
}

// --- autoscaling/v2 HorizontalPodAutoscaler ---------------------------------------------

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct Hpa {
    api_version: String,
    kind: String,
    metadata: ObjectMeta,
    spec: HpaSpec,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct HpaSpec {
    scale_target_ref: CrossVersionObjectReference,
    #[serde(default)]
    min_replicas: Option<i32>,
    max_replicas: i32,
    #[serde(default)]
    metrics: Vec<MetricSpec>,
    #[serde(default)]
    behavior: Option<serde_yaml::Value>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct CrossVersionObjectReference {
    api_version: String,
    kind: String,
    name: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct MetricSpec {
    #[serde(rename = "type")]
    kind: String,
    #[serde(default)]
    resource: Option<ResourceMetricSource>,
    #[serde(default)]
    pods: Option<serde_yaml::Value>,
    #[serde(default)]
    object: Option<serde_yaml::Value>,
    #[serde(default)]
    external: Option<serde_yaml::Value>,
    #[serde(default)]
    container_resource: Option<serde_yaml::Value>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct ResourceMetricSource {
    name: String,
    target: MetricTarget,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct MetricTarget {
    #[serde(rename = "type")]
    kind: String,
    #[serde(default)]
    average_utilization: Option<i32>,
    #[serde(default)]
    average_value: Option<serde_yaml::Value>,
    #[serde(default)]
    value: Option<serde_yaml::Value>,
}

// --- policy/v1 PodDisruptionBudget ------------------------------------------------------

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct Pdb {
    api_version: String,
    kind: String,
    metadata: ObjectMeta,
    spec: PdbSpec,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct PdbSpec {
    #[serde(default)]
    min_available: Option<IntOrString>,
    #[serde(default)]
    max_unavailable: Option<IntOrString>,
    selector: LabelSelector,
    #[serde(default)]
    unhealthy_pod_eviction_policy: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum IntOrString {
    Int(i32),
    Percent(String),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct LabelSelector {
    #[serde(default)]
    match_labels: BTreeMap<String, String>,
    #[serde(default)]
    match_expressions: Vec<serde_yaml::Value>,
}

/// The Deployment's name, replicas and pod labels (read leniently: tests/container runs it).
fn deployment() -> (String, i64, BTreeMap<String, String>) {
    let d = deployment_doc();
    let labels = serde_yaml::from_value(d["spec"]["template"]["metadata"]["labels"].clone())
        .expect("pod labels");
    (
        d["metadata"]["name"].as_str().unwrap().to_owned(),
        d["spec"]["replicas"].as_i64().unwrap_or(1),
        labels,
    )
}

fn deployment_doc() -> serde_yaml::Value {
    let text = std::fs::read_to_string(k8s("deployment.yaml")).unwrap();
    serde_yaml::from_str(&text).unwrap()
}

/// A DNS-1123 label: 1-63 of [a-z0-9-], starting and ending alphanumeric.
fn dns_label(s: &str) -> bool {
    (1..=63).contains(&s.len())
        && s.bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-')
        && !s.starts_with('-')
        && !s.ends_with('-')
}

/// A label value or the name part of a key: at most 63 of [A-Za-z0-9-_.], alphanumeric at
/// both ends (values may be empty).
fn label_part(s: &str) -> bool {
    s.len() <= 63
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'))
        && (s.is_empty()
            || (s.as_bytes()[0].is_ascii_alphanumeric()
                && s.as_bytes()[s.len() - 1].is_ascii_alphanumeric()))
}

/// The API's metadata rules: a DNS-1123 name, the Deployment's namespace (an HPA scales and a
/// PDB selects within its own), label keys `[prefix/]name` and values as the API accepts.
fn check_meta(kind: &str, m: &ObjectMeta) {
    assert!(
        m.name.split('.').all(dns_label) && m.name.len() <= 253,
        "{kind} name `{}`",
        m.name
    );
    let ns = deployment_doc()["metadata"]["namespace"]
        .as_str()
        .map(str::to_owned);
    assert_eq!(
        m.namespace, ns,
        "{kind} namespace differs from the Deployment's"
    );
    for (k, v) in m.labels.iter().chain(&m.annotations) {
        let name = k.rsplit_once('/').map_or(k.as_str(), |(prefix, name)| {
            assert!(
                prefix.split('.').all(dns_label),
                "{kind}: key prefix of `{k}`"
            );
            name
        });
        assert!(!name.is_empty() && label_part(name), "{kind}: key `{k}`");
        if m.labels.contains_key(k) {
            assert!(label_part(v), "{kind}: label {k}={v}");
        }
    }
}

#[test]
fn the_hpa_is_a_valid_autoscaling_v2_object_for_the_deployment() {
    let hpa: Hpa = read("hpa.yaml");
    assert_eq!(
        (hpa.api_version.as_str(), hpa.kind.as_str()),
        ("autoscaling/v2", "HorizontalPodAutoscaler")
    );
    check_meta("HorizontalPodAutoscaler", &hpa.metadata);
    if let Some(b) = &hpa.spec.behavior {
        let keys: Vec<&str> = b
            .as_mapping()
            .expect("behavior is a mapping")
            .keys()
            .map(|k| k.as_str().unwrap_or_default())
            .collect();
        assert!(
            keys.iter().all(|k| matches!(*k, "scaleUp" | "scaleDown")),
            "behavior keys {keys:?}"
        );
    }
    let (name, replicas, _) = deployment();
    let t = &hpa.spec.scale_target_ref;
    assert_eq!(
        (t.api_version.as_str(), t.kind.as_str(), t.name.as_str()),
        ("apps/v1", "Deployment", name.as_str())
    );
    let min = hpa.spec.min_replicas.unwrap_or(1);
    assert!(min >= 1, "minReplicas {min} must be >= 1");
    assert!(
        hpa.spec.max_replicas >= min,
        "maxReplicas {} must be >= minReplicas {min}",
        hpa.spec.max_replicas
    );
    assert!(
        (min as i64..=hpa.spec.max_replicas as i64).contains(&replicas),
        "the Deployment's replicas {replicas} lie outside the HPA's [{min}, {}]",
        hpa.spec.max_replicas
    );
    assert!(!hpa.spec.metrics.is_empty(), "an HPA without metrics");
    for m in &hpa.spec.metrics {
        // `type` names the one source that is set.
        let set: Vec<&str> = [
            ("Resource", m.resource.is_some()),
            ("Pods", m.pods.is_some()),
            ("Object", m.object.is_some()),
            ("External", m.external.is_some()),
            ("ContainerResource", m.container_resource.is_some()),
        ]
        .into_iter()
        .filter_map(|(k, on)| on.then_some(k))
        .collect();
        assert_eq!(
            set,
            [m.kind.as_str()],
            "metric of type {} sets {set:?}",
            m.kind
        );
        assert_eq!(m.kind, "Resource", "only Resource metrics are used here");
        let r = m.resource.as_ref().expect("type Resource needs `resource`");
        assert!(
            matches!(r.name.as_str(), "cpu" | "memory"),
            "resource {}",
            r.name
        );
        match r.target.kind.as_str() {
            "Utilization" => {
                let u = r
                    .target
                    .average_utilization
                    .expect("Utilization needs averageUtilization");
                assert!((1..=100).contains(&u), "averageUtilization {u}");
            }
            "AverageValue" => assert!(r.target.average_value.is_some()),
            "Value" => assert!(r.target.value.is_some()),
            other => panic!("target type {other}"),
        }
    }
}

#[test]
fn the_pdb_is_a_valid_policy_v1_object_selecting_the_deployment_pods() {
    let pdb: Pdb = read("pdb.yaml");
    assert_eq!(
        (pdb.api_version.as_str(), pdb.kind.as_str()),
        ("policy/v1", "PodDisruptionBudget")
    );
    check_meta("PodDisruptionBudget", &pdb.metadata);
    let (_, replicas, labels) = deployment();
    let s = &pdb.spec;
    assert!(
        s.min_available.is_some() != s.max_unavailable.is_some(),
        "exactly one of minAvailable and maxUnavailable"
    );
    match s.min_available.as_ref().or(s.max_unavailable.as_ref()) {
        Some(IntOrString::Int(n)) => {
            assert!(*n >= 0);
            if s.min_available.is_some() {
                assert!(
                    (*n as i64) < replicas,
                    "minAvailable {n} of {replicas} replicas blocks every voluntary eviction"
                );
            }
        }
        Some(IntOrString::Percent(p)) => {
            let v: u32 = p
                .strip_suffix('%')
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("`{p}` is neither an integer nor a percentage"));
            assert!(v <= 100, "{p}");
        }
        None => unreachable!(),
    }
    assert!(
        s.selector.match_expressions.is_empty(),
        "matchLabels only (the check compares them with the pod labels)"
    );
    if let Some(p) = &s.unhealthy_pod_eviction_policy {
        assert!(
            matches!(p.as_str(), "IfHealthyBudget" | "AlwaysAllow"),
            "{p}"
        );
    }
    assert!(!s.selector.match_labels.is_empty(), "an empty selector");
    for (k, v) in &s.selector.match_labels {
        assert_eq!(
            labels.get(k),
            Some(v),
            "the PDB selects {k}={v}, which the Deployment's pods do not carry"
        );
    }
}

#[test]
fn an_unknown_field_is_refused() {
    // The check is strict: a misplaced field (here `replicas` under an HPA's spec) fails.
    let text = std::fs::read_to_string(k8s("hpa.yaml"))
        .unwrap()
        .replace("  maxReplicas:", "  replicas: 3\n  maxReplicas:");
    let e = serde_yaml::from_str::<Hpa>(&text).unwrap_err().to_string();
    assert!(e.contains("unknown field `replicas`"), "{e}");
}
