//! Model files are checked, not trusted: each corrupt file below (a small trained model whose
//! JSON is edited by hand) is a typed load error naming what is wrong, never a hang or a panic
//! at prediction time.

use chrono::NaiveDate;
use plf::models::{AnyModel, GbdtParams, MlpParams, TreeParams};
use plf::{
    CleaningParams, InvalidModel, ModelKind, ModelParams, PersistError, Predictor, Prepared,
    Regressor, N_FEATURES,
};
use serde_json::{json, Value};

/// Small, fast models of every kind trained on the synthetic history.
fn small_params() -> ModelParams {
    ModelParams {
        tree: TreeParams {
            max_depth: 3,
            ..TreeParams::default()
        },
        gbdt: GbdtParams {
            n_trees: 3,
            max_depth: 2,
            ..GbdtParams::default()
        },
        nn: MlpParams {
            hidden: [4, 3],
            epochs: 1,
            ..MlpParams::default()
        },
        ..ModelParams::default()
    }
}

/// The saved JSON of a small trained predictor of `kind`.
fn saved(kind: ModelKind) -> Value {
    let data = plf::synthetic_dataset();
    let train_to = NaiveDate::from_ymd_opt(2014, 12, 6).unwrap();
    let prep = Prepared::new(&data, train_to, None, &CleaningParams::default()).unwrap();
    let p = Predictor::from_prepared(data.line, train_to, &prep, kind, &small_params()).unwrap();
    serde_json::from_str(&p.to_json()).unwrap()
}

/// Loads an edited file, expecting a typed invalid-model error; returns it and its message.
fn invalid(v: &Value) -> (InvalidModel, String) {
    match Predictor::from_json(&v.to_string()) {
        Err(e @ PersistError::InvalidModel { .. }) => {
            let msg = e.to_string();
            let PersistError::InvalidModel { source, .. } = e else {
                unreachable!()
            };
            (source, msg)
        }
        other => panic!("expected an invalid-model error, got {other:?}"),
    }
}

/// Loads an edited file, expecting a bad-field error; returns its path.
fn bad_field(v: &Value) -> String {
    match Predictor::from_json(&v.to_string()) {
        Err(PersistError::Field { path, .. }) => path,
        other => panic!("expected a bad-field error, got {other:?}"),
    }
}

/// The index of the first split node of a tree's JSON.
fn first_split(nodes: &Value) -> usize {
    nodes
        .as_array()
        .unwrap()
        .iter()
        .position(|n| n["feature"] != json!(255))
        .expect("the small tree has a split")
}

#[test]
fn unedited_files_of_every_kind_load() {
    for kind in ModelKind::ALL {
        let v = saved(kind);
        let p = Predictor::from_json(&v.to_string()).unwrap();
        p.model.validate().unwrap();
        assert_eq!(p.model.name(), kind.name());
        // The model alone loads as well.
        let m = AnyModel::from_json(&v["model"].to_string()).unwrap();
        assert_eq!(m, p.model);
    }
}

#[test]
fn a_tree_node_pointing_at_itself_or_backwards_is_rejected() {
    let mut v = saved(ModelKind::Tree);
    let i = first_split(&v["model"]["nodes"]);
    v["model"]["nodes"][i]["left"] = json!(i);
    let (e, msg) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::OutOfRange { path, .. } if *path == format!("nodes[{i}].left")),
        "{e:?}"
    );
    assert!(
        msg.contains("cycle") && msg.contains("invalid tree model"),
        "{msg}"
    );

    // A child pointing back to the root: a cycle through two nodes.
    let mut v = saved(ModelKind::Tree);
    let nodes = v["model"]["nodes"].as_array().unwrap().clone();
    let (k, _) = nodes
        .iter()
        .enumerate()
        .skip(1)
        .find(|(_, n)| n["feature"] != json!(255))
        .expect("a second split");
    v["model"]["nodes"][k]["right"] = json!(0);
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::OutOfRange { path, value, .. }
            if *path == format!("nodes[{k}].right") && value == "0"),
        "{e:?}"
    );
}

#[test]
fn a_tree_index_out_of_range_is_rejected() {
    let mut v = saved(ModelKind::Tree);
    let i = first_split(&v["model"]["nodes"]);
    v["model"]["nodes"][i]["right"] = json!(1_000_000);
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::OutOfRange { path, .. } if *path == format!("nodes[{i}].right")),
        "{e:?}"
    );

    let mut v = saved(ModelKind::Tree);
    v["model"]["nodes"][i]["feature"] = json!(N_FEATURES);
    let (e, msg) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::OutOfRange { path, .. } if *path == format!("nodes[{i}].feature")),
        "{e:?}"
    );
    assert!(msg.contains("feature index 0..=8"), "{msg}");

    // A feature index that does not even fit the field's type: the path names the field.
    let mut v = saved(ModelKind::Tree);
    v["model"]["nodes"][i]["feature"] = json!(300);
    assert_eq!(bad_field(&v), format!("model.nodes[{i}].feature"));
}

#[test]
fn a_split_on_a_non_finite_threshold_is_rejected() {
    // JSON has no NaN: serde_json writes a NaN as `null`, which is not a number.
    let mut v = saved(ModelKind::Tree);
    let i = first_split(&v["model"]["nodes"]);
    v["model"]["nodes"][i]["threshold"] = Value::Null;
    assert_eq!(bad_field(&v), format!("model.nodes[{i}].threshold"));
    // An overflowing literal is not read as infinity either.
    let text = saved(ModelKind::Tree).to_string().replacen(
        "\"threshold\":",
        "\"threshold\":1e999,\"x\":",
        1,
    );
    assert!(Predictor::from_json(&text).is_err());
}

#[test]
fn an_empty_tree_or_gbdt_is_rejected() {
    let mut v = saved(ModelKind::Tree);
    v["model"]["nodes"] = json!([]);
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::Empty { path, .. } if path == "nodes"),
        "{e:?}"
    );

    let mut v = saved(ModelKind::Gbdt);
    v["model"]["trees"] = json!([]);
    let (e, msg) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::Empty { path, .. } if path == "trees"),
        "{e:?}"
    );
    assert!(msg.contains("invalid gbdt model"), "{msg}");
}

#[test]
fn a_bad_tree_inside_a_gbdt_is_named_by_its_index() {
    let mut v = saved(ModelKind::Gbdt);
    let i = first_split(&v["model"]["trees"][2]["nodes"]);
    v["model"]["trees"][2]["nodes"][i]["left"] = json!(i);
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::OutOfRange { path, .. }
            if *path == format!("trees[2].nodes[{i}].left")),
        "{e:?}"
    );

    let mut v = saved(ModelKind::Gbdt);
    v["model"]["learning_rate"] = json!(0.0);
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::OutOfRange { path, .. } if path == "learning_rate"),
        "{e:?}"
    );
    // A field of the wrong type names its path through serde_path_to_error.
    let mut v = saved(ModelKind::Gbdt);
    v["model"]["trees"][1]["nodes"][0]["samples"] = json!("many");
    assert_eq!(bad_field(&v), "model.trees[1].nodes[0].samples");
}

#[test]
fn mlp_layers_that_do_not_chain_or_a_wrong_input_width_are_rejected() {
    let mut v = saved(ModelKind::Nn);
    assert_eq!(v["model"]["sizes"], json!([9, 4, 3, 1]));
    v["model"]["sizes"][1] = json!(5);
    let (e, msg) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::LayerMismatch { found, expected, .. } if found != expected),
        "{e:?}"
    );
    assert!(msg.contains("do not chain"), "{msg}");

    let mut v = saved(ModelKind::Nn);
    v["model"]["theta"].as_array_mut().unwrap().pop();
    assert!(matches!(invalid(&v).0, InvalidModel::LayerMismatch { .. }));

    let mut v = saved(ModelKind::Nn);
    v["model"]["sizes"][0] = json!(8);
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::OutOfRange { path, .. } if path == "sizes[0]"),
        "{e:?}"
    );

    // The standardisation has one entry per feature.
    let mut v = saved(ModelKind::Nn);
    v["model"]["x_mean"].as_array_mut().unwrap().pop();
    assert_eq!(bad_field(&v), "model.x_mean");

    let mut v = saved(ModelKind::Nn);
    v["model"]["y_std"] = json!(0.0);
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::OutOfRange { path, .. } if path == "y_std"),
        "{e:?}"
    );
}

#[test]
fn an_empty_mlp_is_rejected() {
    let mut v = saved(ModelKind::Nn);
    v["model"]["sizes"] = json!([]);
    v["model"]["theta"] = json!([]);
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::Shape { path, found: 0, expected: 4 } if path == "sizes"),
        "{e:?}"
    );
}

#[test]
fn a_short_or_wrong_sized_average_table_is_rejected() {
    let mut v = saved(ModelKind::Average);
    v["model"]["table"].as_array_mut().unwrap().pop();
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::Shape { path, found: 6, expected: 7 } if path == "table"),
        "{e:?}"
    );

    let mut v = saved(ModelKind::Average);
    v["model"]["table"][2].as_array_mut().unwrap().pop();
    let (e, _) = invalid(&v);
    assert!(
        matches!(&e, InvalidModel::Shape { path, found: 23, expected: 24 } if path == "table[2]"),
        "{e:?}"
    );
}

#[test]
fn an_unknown_kind_or_a_bad_header_field_names_the_field() {
    let mut v = saved(ModelKind::Tree);
    v["model"]["kind"] = json!("forest");
    assert_eq!(bad_field(&v), "model.kind");
    let mut v = saved(ModelKind::Tree);
    v["train_rows"] = json!(-1);
    assert_eq!(bad_field(&v), "train_rows");
    let mut v = saved(ModelKind::Tree);
    v.as_object_mut().unwrap().remove("model");
    assert_eq!(bad_field(&v), "model");
    // A missing field is named by the object that lacks it.
    let mut v = saved(ModelKind::Gbdt);
    v["model"].as_object_mut().unwrap().remove("baseline");
    assert_eq!(bad_field(&v), "model");
    let mut v = saved(ModelKind::Gbdt);
    v.as_object_mut().unwrap().remove("line");
    match Predictor::from_json(&v.to_string()) {
        Err(e @ PersistError::Field { .. }) => {
            assert!(e.to_string().contains("missing field `line`"), "{e}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn plain_serde_deserialisation_validates_too() {
    let mut v = saved(ModelKind::Gbdt);
    v["model"]["trees"][0]["nodes"][0]["left"] = json!(0);
    let e = serde_json::from_value::<AnyModel>(v["model"].clone()).unwrap_err();
    assert!(e.to_string().contains("trees[0].nodes[0].left"), "{e}");
    assert!(serde_json::from_value::<Predictor>(v).is_err());
}

#[test]
fn validated_models_predict_any_finite_row_without_panicking() {
    let extreme = [f64::MAX, f64::MIN, 1e300, -1e300, f64::MIN_POSITIVE];
    let ordinary = [0.0, -1.0, 23.0, 7.0, 1e6, -1e6];
    for kind in ModelKind::ALL {
        let p = Predictor::from_json(&saved(kind).to_string()).unwrap();
        for v in extreme {
            // Any finite row: no panic and no endless walk (a network may overflow to ±inf).
            let _ = p.predict_row(&[v; N_FEATURES]);
        }
        for v in ordinary {
            let y = p.predict_row(&[v; N_FEATURES]);
            assert!((0.0..=1.0).contains(&y), "{} {v} -> {y}", kind.name());
        }
    }
}
