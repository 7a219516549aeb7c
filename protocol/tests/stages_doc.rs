//! `docs/stages.md` is generated from `protocol::schema`: this test fails when they differ.
//! Regenerate with `CASCADE_BLESS=1 cargo test -p protocol --test stages_doc`.

#[test]
fn docs_stages_md_matches_the_protocol_crate() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/stages.md");
    let want = protocol::schema::stages_md();
    if std::env::var_os("CASCADE_BLESS").is_some() {
        std::fs::write(path, &want).unwrap();
    }
    let have = std::fs::read_to_string(path).unwrap_or_default();
    assert!(
        have == want,
        "docs/stages.md is out of date with protocol/src/schema.rs: regenerate it with CASCADE_BLESS=1 cargo test -p protocol --test stages_doc"
    );
}
