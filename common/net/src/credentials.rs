//! The secured profile: what a fleet needs so that no participant can speak for another
//! (WIRE.md, *Security*). One certificate authority; a certificate per identity, its
//! common name the identity (a drone's is its agent id); the Zenoh configs that use them:
//! a router that accepts only mutually authenticated TLS and enforces per-identity
//! `access_control` rules (default deny), and one client config per identity with its
//! certificate, its key and the CA inline (one self-contained file per participant).
//!
//! # Roles and their rights (enforced by the router, by certificate common name)
//! - coordinator: publishes plans, status and rejections, declares `alive/coordinator`,
//!   its candidate token and the plan-service queryable; hears intents, states, the
//!   other coordinators' plans and status, every liveliness token;
//! - agent `<id>`: publishes its own intent and state and declares its own
//!   `alive/agent/<id>`; hears its own plan, the status and `alive/coordinator`;
//! - monitor: subscribes to and queries the fleet's keys; publishes nothing.
//!
//! Zenoh 1.10's TLS links take no revocation list: an identity is revoked by leaving it
//! out of the router's rules (write the fleet again without it and restart the router):
//! its link still opens, but nothing it sends is let in and nothing reaches it.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use ntm_wire::{FleetKeys, Id};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
};
use serde_json::{Value, json};

/// The common name of the router's certificate (clients check its subject alternative
/// names, the hosts they dial, not this).
pub const ROUTER_COMMON_NAME: &str = "ntm-router";

/// Why credentials could not be made, read or written.
#[derive(Debug, thiserror::Error)]
pub enum CredentialsError {
    /// Two identities share a name (a certificate's common name must say who it is).
    #[error("identity {0} is named twice (coordinators, agents and monitors share one namespace)")]
    Duplicate(Id),
    /// An endpoint the clients dial is not a `tls/<host>:<port>` endpoint.
    #[error("router endpoint {0:?}: expected tls/<host>:<port>")]
    Endpoint(String),
    /// No identity of a role the fleet cannot run without.
    #[error("no {0} identity: a fleet needs at least one")]
    Missing(&'static str),
    /// The validity period is not a positive number of days.
    #[error("validity of {0} days: expected 1 or more")]
    Validity(u32),
    /// rcgen refused (a name, a key, a signature).
    #[error("certificate for {subject}")]
    Certificate {
        /// Whose certificate.
        subject: String,
        /// rcgen's error.
        #[source]
        source: rcgen::Error,
    },
    /// A file could not be read or written.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
}

/// Who may join one fleet, by role.
#[derive(Clone, Debug)]
pub struct FleetIdentities {
    /// The fleet (the `<fleet>` chunk of every key the rules name).
    pub fleet: Id,
    /// Coordinators (each its own certificate; any may be active).
    pub coordinators: Vec<Id>,
    /// Drones: a certificate each, whose common name is the agent id.
    pub agents: Vec<Id>,
    /// Read-only monitors (and plan-service clients).
    pub monitors: Vec<Id>,
}

impl FleetIdentities {
    /// Every identity once, or the first name used twice.
    fn check(&self) -> Result<(), CredentialsError> {
        if self.coordinators.is_empty() {
            return Err(CredentialsError::Missing("coordinator"));
        }
        let mut seen = BTreeSet::new();
        match self.coordinators.iter().chain(&self.agents).chain(&self.monitors).find(|id| !seen.insert(*id)) {
            Some(id) => Err(CredentialsError::Duplicate(id.clone())),
            None => Ok(()),
        }
    }
}

/// What [`write_fleet`] makes.
#[derive(Clone, Debug)]
pub struct CredentialsSpec {
    /// The identities.
    pub identities: FleetIdentities,
    /// The endpoints the clients dial (`tls/<host>:<port>`); their hosts are the names the
    /// router's certificate is valid for.
    pub router_endpoints: Vec<String>,
    /// Further names (DNS names or IP addresses) the router's certificate is valid for.
    pub router_names: Vec<String>,
    /// The endpoints the router listens on.
    pub router_listen: Vec<String>,
    /// How long the identities' certificates are valid (days from now); the CA is valid ten
    /// times as long.
    pub valid_days: u32,
}

/// The files of a fleet's credentials folder, by role (see [`write_fleet`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FleetFiles {
    root: PathBuf,
}

impl FleetFiles {
    /// The files under `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }
    /// `ca.pem`: the certificate authority's certificate (public).
    pub fn ca_certificate(&self) -> PathBuf {
        self.root.join("ca.pem")
    }
    /// `ca.key.pem`: the authority's private key: keep it off the fleet; it signs new
    /// identities (a later [`write_fleet`] into the same folder reuses it).
    pub fn ca_key(&self) -> PathBuf {
        self.root.join("ca.key.pem")
    }
    /// `router.json5`: the router's Zenoh config (TLS listener, mTLS, access control).
    pub fn router(&self) -> PathBuf {
        self.root.join("router.json5")
    }
    /// The folder of the drones' configs, `agents/` (`agent-sim --agent-configs`).
    pub fn agents_dir(&self) -> PathBuf {
        self.root.join("agents")
    }
    /// `agents/<id>.json5`: drone `id`'s Zenoh config.
    pub fn agent(&self, id: &Id) -> PathBuf {
        config_in(&self.agents_dir(), id)
    }
    /// `coordinators/<id>.json5`.
    pub fn coordinator(&self, id: &Id) -> PathBuf {
        config_in(&self.root.join("coordinators"), id)
    }
    /// `monitors/<id>.json5`.
    pub fn monitor(&self, id: &Id) -> PathBuf {
        config_in(&self.root.join("monitors"), id)
    }
}

/// Identity `id`'s config in a folder of configs (e.g. `agent-sim --agent-configs`):
/// `<dir>/<id>.json5`.
pub fn config_in(dir: &Path, id: &Id) -> PathBuf {
    dir.join(format!("{id}.json5"))
}

/// A certificate and its private key, PEM.
#[derive(Clone)]
struct Identity {
    certificate_pem: String,
    key_pem: String,
}

impl std::fmt::Debug for Identity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Identity { .. }") // never print a private key
    }
}

/// The fleet's certificate authority.
struct Authority {
    certificate_pem: String,
    issuer: Issuer<'static, KeyPair>,
}

impl std::fmt::Debug for Authority {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Authority { .. }")
    }
}

/// The period `[now − 1 h, now + days]`: an hour back so that clocks a little behind
/// the issuer's still accept a new certificate.
fn validity(days: u32) -> (time::OffsetDateTime, time::OffsetDateTime) {
    let now = time::OffsetDateTime::now_utc();
    (now - time::Duration::hours(1), now + time::Duration::days(days.into()))
}

fn cert_error(subject: &str) -> impl FnOnce(rcgen::Error) -> CredentialsError + '_ {
    move |source| CredentialsError::Certificate { subject: subject.to_owned(), source }
}

impl Authority {
    /// A new CA (a fresh ECDSA P-256 key; keys are never seeded).
    fn generate(fleet: &Id, days: u32) -> Result<Self, CredentialsError> {
        let subject = format!("ntm fleet {fleet} CA");
        let err = || cert_error(&subject);
        let mut params = CertificateParams::new(Vec::<String>::new()).map_err(err())?;
        params.distinguished_name.push(DnType::CommonName, subject.as_str());
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::DigitalSignature];
        (params.not_before, params.not_after) = validity(days);
        let key = KeyPair::generate().map_err(err())?;
        let certificate_pem = params.self_signed(&key).map_err(err())?.pem();
        Ok(Self { certificate_pem, issuer: Issuer::new(params, key) })
    }

    /// The CA written earlier in `files`.
    fn load(files: &FleetFiles) -> Result<Self, CredentialsError> {
        let certificate_pem = read(&files.ca_certificate())?;
        let key_pem = read(&files.ca_key())?;
        let err = || cert_error("the fleet's CA");
        let key = KeyPair::from_pem(&key_pem).map_err(err())?;
        let issuer = Issuer::from_ca_cert_pem(&certificate_pem, key).map_err(err())?;
        Ok(Self { certificate_pem, issuer })
    }

    /// A certificate for `common_name`, valid for `names` (subject alternative names),
    /// for TLS servers or clients.
    fn issue(
        &self,
        common_name: &str,
        names: &[String],
        usage: ExtendedKeyUsagePurpose,
        period: (time::OffsetDateTime, time::OffsetDateTime),
    ) -> Result<Identity, CredentialsError> {
        let err = || cert_error(common_name);
        let mut params = CertificateParams::new(names.to_vec()).map_err(err())?;
        params.distinguished_name.push(DnType::CommonName, common_name);
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![usage];
        (params.not_before, params.not_after) = period;
        let key = KeyPair::generate().map_err(err())?;
        let certificate = params.signed_by(&key, &self.issuer).map_err(err())?;
        Ok(Identity { certificate_pem: certificate.pem(), key_pem: key.serialize_pem() })
    }
}

fn read(path: &Path) -> Result<String, CredentialsError> {
    std::fs::read_to_string(path).map_err(|source| CredentialsError::Io { path: path.to_owned(), source })
}

fn b64(pem: &str) -> String {
    base64::engine::general_purpose::STANDARD.encode(pem)
}

/// The host of a `tls/<host>:<port>` endpoint (brackets of an IPv6 address removed).
fn endpoint_host(endpoint: &str) -> Result<String, CredentialsError> {
    let bad = || CredentialsError::Endpoint(endpoint.to_owned());
    let address = endpoint.strip_prefix("tls/").ok_or_else(bad)?;
    let address = address.split_once('#').map_or(address, |(a, _)| a); // Zenoh's metadata
    let (host, port) = address.rsplit_once(':').ok_or_else(bad)?;
    port.parse::<u16>().map_err(|_| bad())?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() { Err(bad()) } else { Ok(host.to_owned()) }
}

/// What every config of the profile shares: TLS only, mutual authentication, the CA, no
/// scouting (a participant reaches the fleet only through the router it is told of).
fn tls_base(mode: &str, ca_pem: &str, mut tls: Value) -> Value {
    tls["root_ca_certificate_base64"] = json!(b64(ca_pem));
    tls["enable_mtls"] = json!(true);
    tls["verify_name_on_connect"] = json!(true);
    json!({
        "mode": mode,
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
        "transport": { "link": { "protocols": ["tls"], "tls": tls } },
    })
}

/// A client's config: it dials `endpoints` with its own certificate.
fn client_config(ca_pem: &str, identity: &Identity, endpoints: &[String]) -> Value {
    let tls = json!({
        "connect_certificate_base64": b64(&identity.certificate_pem),
        "connect_private_key_base64": b64(&identity.key_pem),
    });
    let mut config = tls_base("client", ca_pem, tls);
    config["connect"] = json!({ "endpoints": endpoints });
    config
}

/// The router's config: it listens on `listen`, accepts only clients the CA signed, and
/// lets each do only what its role may (see [`access_control`]).
fn router_config(ca_pem: &str, identity: &Identity, listen: &[String], acl: Value) -> Value {
    let tls = json!({
        "listen_certificate_base64": b64(&identity.certificate_pem),
        "listen_private_key_base64": b64(&identity.key_pem),
    });
    let mut config = tls_base("router", ca_pem, tls);
    config["listen"] = json!({ "endpoints": listen });
    config["access_control"] = acl;
    config
}

/// One message kind of Zenoh's access control.
#[derive(Clone, Copy, Debug)]
enum Message {
    Put,
    DeclareSubscriber,
    Query,
    Reply,
    DeclareQueryable,
    LivelinessToken,
    DeclareLivelinessSubscriber,
    LivelinessQuery,
}

impl Message {
    fn name(self) -> &'static str {
        match self {
            Self::Put => "put",
            Self::DeclareSubscriber => "declare_subscriber",
            Self::Query => "query",
            Self::Reply => "reply",
            Self::DeclareQueryable => "declare_queryable",
            Self::LivelinessToken => "liveliness_token",
            Self::DeclareLivelinessSubscriber => "declare_liveliness_subscriber",
            Self::LivelinessQuery => "liveliness_query",
        }
    }
}

/// Rules of one subject: what it may send (ingress, at the router) and what may reach it
/// (egress).
struct Grants {
    /// The subject's id; its rules' ids are `<subject>: <n>`.
    subject: String,
    rules: Vec<Value>,
}

impl Grants {
    /// The grants of `subject`, starting with what every role may learn: which
    /// subscribers and queryables exist in the fleet (so that its publishers and queriers
    /// know where to send; declarations carry key expressions only, never payloads).
    fn new(subject: String, keys: &FleetKeys) -> Self {
        let mut g = Self { subject, rules: Vec::new() };
        g.receive(&[Message::DeclareSubscriber, Message::DeclareQueryable], &[keys.everything()]);
        g
    }
    fn allow(&mut self, ingress: bool, messages: &[Message], keys: &[String]) -> &mut Self {
        let id = format!("{}: {}", self.subject, self.rules.len());
        self.rules.push(json!({
            "id": id,
            "permission": "allow",
            "flows": [if ingress { "ingress" } else { "egress" }],
            "messages": messages.iter().map(|m| m.name()).collect::<Vec<_>>(),
            "key_exprs": keys,
        }));
        self
    }
    fn send(&mut self, messages: &[Message], keys: &[String]) -> &mut Self {
        self.allow(true, messages, keys)
    }
    fn receive(&mut self, messages: &[Message], keys: &[String]) -> &mut Self {
        self.allow(false, messages, keys)
    }
}

fn coordinator_grants(keys: &FleetKeys) -> Grants {
    use Message::*;
    let mut g = Grants::new("coordinators".into(), keys);
    g.send(&[Put], &[keys.plans(), keys.status(), keys.rejections()])
        .send(&[LivelinessToken], &[keys.coordinators_alive(), keys.all_candidates()])
        .send(&[DeclareQueryable, Reply], &[keys.plan_service()])
        .receive(&[Query], &[keys.plan_service()])
        // A split sky: the coordinators ask and answer each other.
        .send(&[DeclareQueryable, Reply, Query], &[keys.regions()])
        .receive(&[Query, Reply], &[keys.regions()])
        .send(&[DeclareSubscriber], &[keys.intents(), keys.states(), keys.plans(), keys.status()])
        .receive(&[Put], &[keys.intents(), keys.states(), keys.plans(), keys.status()])
        .send(&[DeclareLivelinessSubscriber, LivelinessQuery], &[keys.alive()])
        .receive(&[LivelinessToken], &[keys.alive()]);
    g
}

fn agent_grants(keys: &FleetKeys, id: &Id) -> Grants {
    use Message::*;
    let mut g = Grants::new(format!("agent {id}"), keys);
    // Its goal key too, though no role may send goal commands yet: on this profile a
    // drone's goal changes only with its own mission.
    g.send(&[Put], &[keys.intent(id), keys.state(id)])
        .send(&[LivelinessToken], &[keys.agent_alive(id)])
        .send(&[DeclareSubscriber], &[keys.plan(id), keys.status(), keys.goal(id)])
        .receive(&[Put], &[keys.plan(id), keys.status(), keys.goal(id)])
        .send(&[DeclareLivelinessSubscriber, LivelinessQuery], &[keys.coordinators_alive()])
        .receive(&[LivelinessToken], &[keys.coordinators_alive()]);
    g
}

fn monitor_grants(keys: &FleetKeys) -> Grants {
    use Message::*;
    let mut g = Grants::new("monitors".into(), keys);
    g.send(&[DeclareSubscriber, Query, DeclareLivelinessSubscriber, LivelinessQuery], &[keys.everything()])
        .receive(&[Put, Reply, LivelinessToken], &[keys.everything()]);
    g
}

/// The router's `access_control` section: default deny; each group of identities (the
/// coordinators, the monitors, each drone) a subject by certificate common name with its
/// role's rules ([`coordinator_grants`], [`agent_grants`], [`monitor_grants`]).
fn access_control(identities: &FleetIdentities) -> Value {
    let keys = FleetKeys::new(&identities.fleet);
    let mut groups: Vec<(&[Id], Grants)> = vec![(&identities.coordinators, coordinator_grants(&keys))];
    if !identities.monitors.is_empty() {
        groups.push((&identities.monitors, monitor_grants(&keys)));
    }
    groups.extend(identities.agents.iter().map(|id| (std::slice::from_ref(id), agent_grants(&keys, id))));
    let (mut rules, mut subjects, mut policies) = (Vec::new(), Vec::new(), Vec::new());
    for (names, grants) in groups {
        let ids: Vec<Value> = grants.rules.iter().map(|r| r["id"].clone()).collect();
        let names: Vec<&str> = names.iter().map(Id::as_str).collect();
        subjects.push(json!({ "id": grants.subject, "cert_common_names": names }));
        policies.push(json!({ "rules": ids, "subjects": [grants.subject] }));
        rules.extend(grants.rules);
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// Where an identity's config goes, by role.
type PathOf = fn(&FleetFiles, &Id) -> PathBuf;

/// What [`write_fleet`] did.
#[derive(Clone, Debug)]
pub struct Written {
    /// Whether the CA was made now (false: the folder's CA was reused).
    pub new_authority: bool,
    /// Identities written (coordinators, agents, monitors).
    pub identities: usize,
}

/// Writes a fleet's credentials into `files`' folder: the CA (reused when the folder has
/// one, so that certificates already handed out stay valid), the router's config (its
/// rules name exactly the identities of `spec`), and one client config per identity,
/// each with its own newly issued certificate. Private keys are written readable by the
/// owner only.
///
/// # Errors
/// A duplicate identity, a malformed router endpoint, no coordinator, a validity of zero
/// days, a CA that cannot be read, a file that cannot be written.
pub fn write_fleet(files: &FleetFiles, spec: &CredentialsSpec) -> Result<Written, CredentialsError> {
    let ids = &spec.identities;
    ids.check()?;
    if spec.valid_days == 0 {
        return Err(CredentialsError::Validity(0));
    }
    let mut router_names = spec.router_endpoints.iter().map(|e| endpoint_host(e)).collect::<Result<Vec<_>, _>>()?;
    router_names.extend(spec.router_names.iter().cloned());
    router_names.sort();
    router_names.dedup();

    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| CredentialsError::Io { path, source }
    };
    let new_authority = !files.ca_key().exists();
    let ca = if new_authority {
        let ca = Authority::generate(&ids.fleet, spec.valid_days.saturating_mul(10))?;
        std::fs::create_dir_all(&files.root).map_err(io(&files.root))?;
        ntm_common::file::write_atomic_secret(&files.ca_key(), ca.issuer.key().serialize_pem().as_bytes())
            .map_err(io(&files.ca_key()))?;
        ntm_common::file::write_atomic(&files.ca_certificate(), ca.certificate_pem.as_bytes())
            .map_err(io(&files.ca_certificate()))?;
        ca
    } else {
        Authority::load(files)?
    };
    let period = validity(spec.valid_days);
    let write = |path: PathBuf, what: &str, config: &Value| -> Result<(), CredentialsError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io(dir))?;
        }
        let text = format!(
            "// ntm secured profile: {what} (written by `coordinator credentials`; holds a private key)\n{}\n",
            serde_json::to_string_pretty(config).unwrap_or_default()
        );
        ntm_common::file::write_atomic_secret(&path, text.as_bytes()).map_err(io(&path))
    };

    let router = ca.issue(ROUTER_COMMON_NAME, &router_names, ExtendedKeyUsagePurpose::ServerAuth, period)?;
    let router_json = router_config(&ca.certificate_pem, &router, &spec.router_listen, access_control(ids));
    write(files.router(), "the router", &router_json)?;
    let roles: [(&[Id], PathOf, &str); 3] = [
        (&ids.coordinators, FleetFiles::coordinator, "coordinator"),
        (&ids.agents, FleetFiles::agent, "drone"),
        (&ids.monitors, FleetFiles::monitor, "monitor"),
    ];
    let mut identities = 0;
    for (members, path_of, role) in roles {
        for id in members {
            let identity = ca.issue(id.as_str(), &[], ExtendedKeyUsagePurpose::ClientAuth, period)?;
            let config = client_config(&ca.certificate_pem, &identity, &spec.router_endpoints);
            write(path_of(files, id), &format!("{role} {id}"), &config)?;
            identities += 1;
        }
    }
    Ok(Written { new_authority, identities })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(agents: &[&str], monitors: &[&str]) -> CredentialsSpec {
        let ids = |v: &[&str]| v.iter().map(|s| Id::try_from(*s).expect("id")).collect();
        CredentialsSpec {
            identities: FleetIdentities {
                fleet: Id::try_from("f").expect("id"),
                coordinators: ids(&["c"]),
                agents: ids(agents),
                monitors: ids(monitors),
            },
            router_endpoints: vec!["tls/localhost:7447".into()],
            router_names: vec!["10.0.0.1".into()],
            router_listen: vec!["tls/0.0.0.0:7447".into()],
            valid_days: 1,
        }
    }

    #[test]
    fn a_name_used_twice_or_no_coordinator_is_refused() {
        let dir = tempfile::tempdir().expect("dir");
        let files = FleetFiles::new(dir.path());
        let err = write_fleet(&files, &spec(&["a", "c"], &[])).expect_err("c is a coordinator and a drone");
        assert!(matches!(err, CredentialsError::Duplicate(id) if id.as_str() == "c"));
        let mut none = spec(&["a"], &[]);
        none.identities.coordinators.clear();
        assert!(matches!(write_fleet(&files, &none), Err(CredentialsError::Missing("coordinator"))));
        let mut bad = spec(&["a"], &[]);
        bad.router_endpoints = vec!["tcp/localhost:7447".into()];
        assert!(matches!(write_fleet(&files, &bad), Err(CredentialsError::Endpoint(_))));
        assert!(!files.ca_key().exists(), "nothing is written for a refused spec");
    }

    #[test]
    fn each_drone_s_rules_name_its_own_keys_only() {
        let acl = access_control(&spec(&["a", "b"], &["m"]).identities);
        assert_eq!(acl["default_permission"], "deny");
        let rules = acl["rules"].as_array().expect("rules");
        let of_a: Vec<&Value> =
            rules.iter().filter(|r| r["id"].as_str().is_some_and(|id| id.starts_with("agent a:"))).collect();
        assert_eq!(of_a.len(), 7, "drone a's rules");
        for rule in of_a {
            let ingress = rule["flows"][0] == "ingress";
            for key in rule["key_exprs"].as_array().expect("keys").iter().filter_map(Value::as_str) {
                assert!(!key.contains("/b/") && !key.ends_with("/b"), "drone a's rule names drone b: {key}");
                // Nothing a drone sends may reach a key that is not its own or a subscription.
                if ingress && rule["messages"].as_array().is_some_and(|m| m.contains(&json!("put"))) {
                    assert!(key.starts_with("ntm/v1/f/agent/a/"), "drone a may put on {key}");
                }
            }
        }
        // Every policy names rules and subjects that exist (Zenoh refuses the config otherwise).
        let rule_ids: BTreeSet<&str> = rules.iter().filter_map(|r| r["id"].as_str()).collect();
        assert_eq!(rule_ids.len(), rules.len(), "rule ids are unique");
        for policy in acl["policies"].as_array().expect("policies") {
            for id in policy["rules"].as_array().expect("rules").iter().filter_map(Value::as_str) {
                assert!(rule_ids.contains(id), "{id}");
            }
        }
    }

    #[test]
    fn the_fleet_is_written_with_secret_keys_and_its_ca_reused() {
        let dir = tempfile::tempdir().expect("dir");
        let files = FleetFiles::new(dir.path());
        let first = write_fleet(&files, &spec(&["a"], &["m"])).expect("first");
        assert!(first.new_authority && first.identities == 3);
        let ca = std::fs::read(files.ca_certificate()).expect("ca");
        let second = write_fleet(&files, &spec(&["a", "b"], &["m"])).expect("second");
        assert!(!second.new_authority && second.identities == 4);
        assert_eq!(std::fs::read(files.ca_certificate()).expect("ca"), ca, "the CA is reused");
        for path in [files.router(), files.agent(&Id::try_from("b").expect("id")), files.ca_key()] {
            assert!(!std::fs::read_to_string(&path).expect("read").is_empty(), "{}", path.display());
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt as _;
                let mode = std::fs::metadata(&path).expect("meta").permissions().mode() & 0o777;
                assert_eq!(mode, 0o600, "{} is readable by others", path.display());
            }
        }
        // What Zenoh reads: the router's config parses, with its rules.
        let router = crate::config_from_file(&files.router()).expect("the router's config parses");
        assert!(router.get_json("access_control").is_ok_and(|acl| acl.contains("agent b")));
    }

    #[test]
    fn endpoint_hosts() {
        assert_eq!(endpoint_host("tls/router:7447").ok(), Some("router".into()));
        assert_eq!(endpoint_host("tls/127.0.0.1:7447").ok(), Some("127.0.0.1".into()));
        assert_eq!(endpoint_host("tls/[::1]:7447").ok(), Some("::1".into()));
        for bad in ["tcp/router:7447", "tls/router", "tls/:7447", "tls/router:x"] {
            assert!(endpoint_host(bad).is_err(), "{bad}");
        }
    }
}
