//! `logging::init` installs a `tracing` subscriber only: the `log` facade keeps no logger, so a
//! `log` call from a dependency (socketcan depends on `log`) on a cycle thread stays a no-op
//! instead of a synchronous stderr write.

#[test]
fn init_leaves_the_log_facade_off_and_enables_tracing_at_info() {
    std::env::remove_var("RUST_LOG");
    rig_rt::logging::init();
    assert_eq!(log::max_level(), log::LevelFilter::Off);
    assert!(!log::log_enabled!(log::Level::Error));
    assert!(tracing::enabled!(target: "rig_http::audit", tracing::Level::INFO));
    assert!(!tracing::enabled!(tracing::Level::DEBUG));
    // A second call changes nothing and does not panic.
    rig_rt::logging::init();
    assert_eq!(log::max_level(), log::LevelFilter::Off);
}
