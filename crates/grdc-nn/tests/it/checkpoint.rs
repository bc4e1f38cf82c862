//! safetensors checkpoints: bit-exact round trips of parameters and Adam state, exact
//! resume, and clear errors for bad files.

use grdc_nn::{Adam, AdamConfig, Grads, Linear, NnError, ParamStore, Tape, Tensor, TensorFile};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

struct Model {
    store: ParamStore,
    fc: Linear,
    adam: Adam,
}

fn model() -> Model {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut store = ParamStore::new();
    let fc = Linear::new(&mut store, "actor.fc", 3, 2, 1.0, &mut rng);
    let adam = Adam::new(AdamConfig { lr: 1e-2, ..Default::default() }, &store);
    Model { store, fc, adam }
}

fn train_step(m: &mut Model, k: usize) {
    let x = Tensor::from_vec([2, 3], (0..6).map(|i| (i + k) as f32 * 0.1).collect());
    let mut grads = Grads::new();
    let mut tape = Tape::new(&m.store);
    let xv = tape.constant(&x);
    let y = m.fc.forward(&mut tape, xv);
    let y2 = tape.square(y);
    let l = tape.mean(y2);
    tape.backward(l, 1.0, &mut grads);
    drop(tape);
    m.adam.step(&mut m.store, &grads);
}

fn bits(s: &ParamStore) -> Vec<u32> {
    s.ids().flat_map(|id| s.get(id).data().to_vec()).map(f32::to_bits).collect()
}

#[test]
fn resume_is_bit_exact() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut a = model();
    for k in 0..3 {
        train_step(&mut a, k);
    }
    a.store.save_safetensors(&dir.path().join("params.safetensors")).expect("save params");
    a.adam.to_tensor_file(&a.store).save(&dir.path().join("adam.safetensors")).expect("save adam");

    let mut b = model();
    b.store.load_safetensors(&dir.path().join("params.safetensors")).expect("load params");
    let f = TensorFile::load(&dir.path().join("adam.safetensors")).expect("load adam");
    b.adam
        .load_tensor_file(&b.store, &f, &dir.path().join("adam.safetensors"))
        .expect("restore adam");
    assert_eq!(bits(&a.store), bits(&b.store));
    for k in 3..6 {
        train_step(&mut a, k);
        train_step(&mut b, k);
    }
    assert_eq!(bits(&a.store), bits(&b.store), "resumed training diverged");
    let id = a.store.id("actor.fc.weight").expect("id");
    assert_eq!(a.adam.state(id), b.adam.state(id));
    assert_eq!(b.adam.state(id).expect("state").step, 6);
}

#[test]
fn file_uses_pytorch_names_and_f32() {
    let m = model();
    let f = m.store.to_tensor_file();
    let names: Vec<&str> = f.tensors.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["actor.fc.weight", "actor.fc.bias"]);
    let bytes = f.to_bytes();
    let back = TensorFile::from_bytes(&bytes, std::path::Path::new("mem")).expect("parse");
    assert_eq!(back.get("actor.fc.weight"), f.get("actor.fc.weight"));
    // The header names the dtype PyTorch expects.
    let header_len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + header_len]).expect("utf8 header");
    assert!(header.contains("\"dtype\":\"F32\""), "{header}");
}

#[test]
fn bad_files_give_clear_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("p.safetensors");
    let mut other = ParamStore::new();
    other.add("actor.fc.weight", Tensor::zeros([3, 3]));
    other.add("actor.fc.bias", Tensor::zeros([2]));
    other.save_safetensors(&path).expect("save");
    let mut m = model();
    let before = bits(&m.store);
    match m.store.load_safetensors(&path) {
        Err(NnError::Shape { name, expected, actual, .. }) => {
            assert_eq!(name, "actor.fc.weight");
            assert_eq!((expected, actual), (vec![2, 3], vec![3, 3]));
        }
        other => panic!("expected a shape error, got {other:?}"),
    }
    assert_eq!(bits(&m.store), before, "a failed load must not change parameters");
    let mut partial = ParamStore::new();
    partial.add("actor.fc.weight", Tensor::zeros([2, 3]));
    partial.save_safetensors(&path).expect("save");
    assert!(
        matches!(m.store.load_safetensors(&path), Err(NnError::Missing { name, .. }) if name == "actor.fc.bias")
    );
    std::fs::write(&path, b"not a safetensors file").expect("write");
    assert!(matches!(m.store.load_safetensors(&path), Err(NnError::Format { .. })));
    assert!(matches!(
        m.store.load_safetensors(&dir.path().join("absent")),
        Err(NnError::Io { .. })
    ));
}

#[test]
fn adam_reset_rows_zeroes_only_those_rows() {
    let mut m = model();
    train_step(&mut m, 0);
    let id = m.store.id("actor.fc.weight").expect("id");
    m.adam.reset_rows(id, &[1]);
    let st = m.adam.state(id).expect("state");
    assert!(st.exp_avg.row(1).iter().all(|&v| v == 0.0));
    assert!(st.exp_avg_sq.row(1).iter().all(|&v| v == 0.0));
    assert!(st.exp_avg.row(0).iter().any(|&v| v != 0.0));
    assert_eq!(st.step, 1);
}

/// A safetensors file with a tensor of more dimensions than a shape holds is refused by
/// name (a crafted or foreign file), not a panic.
#[test]
fn a_tensor_of_too_many_dimensions_is_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("deep.safetensors");
    let header = br#"{"x":{"dtype":"F32","shape":[1,1,1,1,1,1,1],"data_offsets":[0,4]}}"#;
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header);
    bytes.extend_from_slice(&1.0f32.to_le_bytes());
    std::fs::write(&path, &bytes).expect("write");
    match TensorFile::load(&path) {
        Err(e @ NnError::Rank { .. }) => {
            let text = e.to_string();
            assert!(text.contains("\"x\" has 7 dimensions, at most 6"), "{text}");
        }
        other => panic!("expected a rank error, got {other:?}"),
    }
}

/// An optimiser file with a step count the bias corrections cannot take, or a learning rate
/// that is not a finite non-negative number, is refused naming the key, and a refused file
/// (also one whose later moments are missing) leaves the optimiser as it was.
#[test]
fn bad_optimiser_metadata_is_refused_and_changes_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("adam.safetensors");
    let mut m = model();
    train_step(&mut m, 0);
    let good = m.adam.to_tensor_file(&m.store);
    let mut fresh = model();
    train_step(&mut fresh, 3);
    train_step(&mut fresh, 4);
    let state =
        |a: &Adam, s: &ParamStore| -> Vec<_> { s.ids().map(|id| a.state(id).cloned()).collect() };
    let before = state(&fresh.adam, &fresh.store);
    let lr_before = fresh.adam.groups()[0].lr;
    let nan = format!("{:08x}", f32::NAN.to_bits());
    let inf = format!("{:08x}", f32::INFINITY.to_bits());
    let negative = format!("{:08x}", (-1e-3f32).to_bits());
    let cases: Vec<(&str, String, &str)> = vec![
        ("step.actor.fc.weight", "18446744073709551615".into(), "is not a step count below"),
        ("step.actor.fc.weight", "2147483647".into(), "is not a step count below"),
        ("lr.0", nan, "learning rate NaN is not finite"),
        ("lr.0", inf, "learning rate inf is not finite"),
        ("lr.0", negative, "learning rate -0.001 is not finite and non-negative"),
    ];
    for (key, value, says) in cases {
        let mut f = good.clone();
        f.metadata.insert(key.to_string(), value);
        let err = fresh.adam.load_tensor_file(&fresh.store, &f, &path).unwrap_err().to_string();
        assert!(err.contains(key) && err.contains(says), "{key}: {err}");
        assert_eq!(state(&fresh.adam, &fresh.store), before, "{key}: the state changed");
        assert_eq!(fresh.adam.groups()[0].lr, lr_before);
    }
    // The bias's moments missing: refused after the weight's were read, and nothing changed.
    let mut f = good.clone();
    f.tensors.retain(|(n, _)| !n.starts_with("actor.fc.bias"));
    let err = fresh.adam.load_tensor_file(&fresh.store, &f, &path).unwrap_err();
    assert!(matches!(err, NnError::Missing { .. }), "{err}");
    assert_eq!(state(&fresh.adam, &fresh.store), before, "a partial load");
    fresh.adam.load_tensor_file(&fresh.store, &good, &path).expect("the good file loads");
    assert_eq!(state(&fresh.adam, &fresh.store), state(&m.adam, &m.store));
}
