//! Event files written by the logger decode with verified checksums.

use grdc_run::metrics::{LoggerPaths, MetricsLogger, Row, keys};
use grdc_run::tfevents::{FILE_VERSION, read_event_file, read_records};

#[test]
fn logger_event_file_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let tf = dir.path().join("events.out.tfevents.1700000000.host");
    let paths = LoggerPaths { dir: dir.path().to_path_buf(), tfevents: Some(tf.clone()) };
    let mut log = MetricsLogger::create(&paths, &[], 1_700_000_000.0).unwrap();
    log.log(
        &Row::new(1000).with(keys::SPS, 1234.5).with(keys::TRAIN_WIN_RATE, 0.25),
        1_700_000_001.5,
    )
    .unwrap();
    log.log(
        &Row::new(2000).with(keys::LOSS_POLICY, f64::NAN).with(keys::LOSS_VALUE, 2.0),
        1_700_000_002.0,
    )
    .unwrap();
    drop(log);
    let events = read_event_file(&tf).unwrap();
    assert_eq!(events.len(), 3);
    assert_eq!(events[0].file_version.as_deref(), Some(FILE_VERSION));
    assert_eq!(events[0].wall_time, 1_700_000_000.0);
    assert_eq!(events[1].step, 1000);
    assert_eq!(events[1].wall_time, 1_700_000_001.5);
    assert_eq!(
        events[1].scalars,
        vec![("sps".to_string(), 1234.5), ("train/win_rate".to_string(), 0.25)]
    );
    // NaN is not sent to TensorBoard.
    assert_eq!(events[2].scalars, vec![("loss/value".to_string(), 2.0)]);
    // Flipping any byte of the file breaks a checksum.
    let bytes = std::fs::read(&tf).unwrap();
    for i in (0..bytes.len()).step_by(7) {
        let mut b = bytes.clone();
        b[i] ^= 0x20;
        assert!(read_records(&b).is_err(), "byte {i}");
    }
}
