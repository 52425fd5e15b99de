//! The live view that acts (`kestrel fly --live --live-control`, docs/architecture.md §11): a
//! Foxglove client reads and sets the flight's parameters and calls the `swap`, `fault` and
//! `stop` services. Setting a parameter is a `kestrel set`, and calling a service a
//! `kestrel swap`, `kestrel fault` or `kestrel stop`: the monitor sends the same request to the
//! supervisor on `set_request` / `swap_request` / `operate_request`, and answers the client with
//! the reply it got (the parameters as applied, or as they stand when refused; the swap's
//! outcome; what was done, at which tick, or why nothing was).
//!
//! The monitor is off the loop's path, and this is off the monitor's: the Foxglove SDK calls the
//! handlers on its own threads, which hand each request to one requester thread of the monitor
//! process; it owns the iceoryx2 ports, sends, and waits for the reply. The parameters' values
//! the clients see are the flight's: the configuration's, then every `ParameterSet` the plant
//! acknowledges, whoever asked ([`LiveControl::parameter_set`]).

use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use controller::{Change, ControllerConfig, LawKind, Tunable};
use foxglove::websocket::service::{Request, Responder, Service, ServiceSchema};
use foxglove::websocket::{AnyClient, GetParametersResponder, Parameter, ParameterHandler, ParameterValue, SetParametersResponder};
use runtime::channel::Namespace;
use runtime::protocol::{
    OperateRequest, Operation, ReplyKind, SetRequest, SwapReply, SwapRequest, OPERATE_REPLY, OPERATE_REQUEST, SET_REPLY, SET_REQUEST,
    SWAP_REPLY, SWAP_REQUEST,
};
use runtime::request::{request_id, AskError};

/// How long a set waits for the plant's acknowledgement.
const SET_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a swap waits for its outcome (the shadow's start and its 200 on-time commands).
const SWAP_TIMEOUT: Duration = Duration::from_secs(60);
/// How long a stop or a fault waits for the supervisor's answer (it answers at once).
const OPERATE_TIMEOUT: Duration = Duration::from_secs(10);

/// What to do with a request's final reply (or why there is none).
type Done = Box<dyn FnOnce(Result<SwapReply, String>) + Send>;

/// A request for the supervisor (boxed: they are kilobytes), and what to do with its answer.
enum Job {
    Set(Box<SetRequest>, Done),
    Swap(Box<SwapRequest>, Done),
    Operate(Box<OperateRequest>, Done),
}

impl Job {
    /// What to do with the answer.
    fn done(self) -> Done {
        match self {
            Job::Set(_, done) | Job::Swap(_, done) | Job::Operate(_, done) => done,
        }
    }
}

/// What the live view's clients may do to the flight, and the parameters as they stand.
pub struct LiveControl {
    values: Arc<Mutex<ControllerConfig>>,
    /// The flight's parameters, by index ([`ControllerConfig::tunables`]).
    tunables: Arc<[Tunable]>,
    jobs: Option<mpsc::Sender<Job>>,
    requester: Option<JoinHandle<()>>,
}

impl LiveControl {
    /// Control of the flight `run_id`, whose `[controller]` section starts as `gains`.
    pub fn new(run_id: &str, gains: ControllerConfig) -> Self {
        let (jobs, queue) = mpsc::channel::<Job>();
        let run_id = run_id.to_string();
        let requester =
            std::thread::Builder::new().name("live-control".into()).spawn(move || requester(&run_id, &queue)).expect("a thread starts");
        let tunables = gains.tunables().into();
        Self { values: Arc::new(Mutex::new(gains)), tunables, jobs: Some(jobs), requester: Some(requester) }
    }

    /// The parameter handler for the server (`Capability::Parameters`).
    pub fn parameters(&self) -> Arc<dyn ParameterHandler> {
        Arc::new(LiveParameters {
            values: Arc::clone(&self.values),
            tunables: Arc::clone(&self.tunables),
            jobs: Mutex::new(self.jobs.clone().expect("open")),
        })
    }

    /// The services for the server: `swap`, `fault`, `stop`.
    pub fn services(&self) -> Vec<Service> {
        let jobs = || Mutex::new(self.jobs.clone().expect("open"));
        let schema = ServiceSchema::new("kestrel.swap")
            .with_request("json", foxglove::Schema::new("kestrel.SwapCall", "jsonschema", SWAP_CALL_SCHEMA.as_bytes()))
            .with_response("json", foxglove::Schema::new("kestrel.SwapOutcome", "jsonschema", SWAP_OUTCOME_SCHEMA.as_bytes()));
        let operation = |name: &str, call_name: &str, call: &'static str| {
            ServiceSchema::new(format!("kestrel.{name}"))
                .with_request("json", foxglove::Schema::new(call_name, "jsonschema", call.as_bytes()))
                .with_response("json", foxglove::Schema::new("kestrel.Done", "jsonschema", DONE_SCHEMA.as_bytes()))
        };
        vec![
            Service::builder("swap", schema).handler(SwapService { jobs: jobs() }),
            Service::builder("fault", operation("fault", "kestrel.FaultCall", FAULT_CALL_SCHEMA))
                .handler(OperateService { operation: Operation::Fault, jobs: jobs() }),
            Service::builder("stop", operation("stop", "kestrel.StopCall", STOP_CALL_SCHEMA))
                .handler(OperateService { operation: Operation::Stop, jobs: jobs() }),
        ]
    }

    /// The plant acknowledged `change`: the clients' values follow it. Returns the parameter
    /// as a client sees it, for publishing.
    pub fn parameter_set(&self, change: &Change) -> Parameter {
        retune_one(&mut self.values.lock().unwrap_or_else(|poisoned| poisoned.into_inner()), change.index, change.value);
        let name = self.tunables.get(change.index).map_or_else(|| format!("parameter {}", change.index), |t| t.key.to_string());
        Parameter::float64(name, change.value)
    }
}

impl Drop for LiveControl {
    fn drop(&mut self) {
        // The requester's ports close before the monitor ends, so that the run leaves nothing.
        self.jobs = None;
        if let Some(requester) = self.requester.take() {
            let _ = requester.join();
        }
    }
}

/// The JSON schema of a `swap` call: a law by name, or an executable with its arguments.
const SWAP_CALL_SCHEMA: &str = r#"{"type":"object","properties":{"to":{"type":"string","enum":["dsmndobc","pd","smc"]},"exec":{"type":"array","items":{"type":"string"}}},"additionalProperties":false}"#;
/// The JSON schema of a `swap` call's answer.
const SWAP_OUTCOME_SCHEMA: &str = r#"{"type":"object","properties":{"outcome":{"type":"string"},"generation":{"type":"integer"},"tick":{"type":"integer"},"message":{"type":"string"}}}"#;
/// The JSON schema of a `fault` call: `ACTION:ROLE[:DURATION]`, as `kestrel fault` takes it.
const FAULT_CALL_SCHEMA: &str =
    r#"{"type":"object","properties":{"fault":{"type":"string"}},"required":["fault"],"additionalProperties":false}"#;
/// The JSON schema of a `stop` call: nothing.
const STOP_CALL_SCHEMA: &str = r#"{"type":"object","additionalProperties":false}"#;
/// The JSON schema of a `fault` or `stop` call's answer: what was done, at the plant's tick.
const DONE_SCHEMA: &str =
    r#"{"type":"object","properties":{"outcome":{"type":"string"},"tick":{"type":"integer"},"message":{"type":"string"}}}"#;

struct LiveParameters {
    values: Arc<Mutex<ControllerConfig>>,
    tunables: Arc<[Tunable]>,
    jobs: Mutex<mpsc::Sender<Job>>,
}

impl LiveParameters {
    /// The values of `names` (every parameter when empty) as they stand.
    fn current(&self, names: &[String]) -> Vec<Parameter> {
        current(&self.values, &self.tunables, names)
    }
}

impl ParameterHandler for LiveParameters {
    fn get(&self, _client: AnyClient, names: Vec<String>, _request_id: Option<String>, responder: GetParametersResponder) {
        responder.respond(self.current(&names));
    }

    fn set(&self, _client: AnyClient, parameters: Vec<Parameter>, _request_id: Option<String>, responder: SetParametersResponder) {
        let names: Vec<String> = parameters.iter().map(|p| p.name.clone()).collect();
        let changes: Vec<String> = parameters
            .iter()
            .map(|p| {
                let value = match &p.value {
                    Some(ParameterValue::Float64(v)) => vehicle::bounds::number(*v),
                    Some(ParameterValue::Integer(v)) => v.to_string(),
                    Some(other) => format!("{other:?}"),
                    None => "(unset)".to_string(),
                };
                format!("{}={value}", p.name)
            })
            .collect();
        let request = match SetRequest::new(request_id(), &changes) {
            Ok(request) => request,
            Err(error) => {
                tell(&format!("a live set was refused: {error}"));
                return responder.respond(self.current(&names));
            }
        };
        let (values, tunables) = (Arc::clone(&self.values), Arc::clone(&self.tunables));
        let done = move |reply: Result<SwapReply, String>| {
            match reply {
                Ok(reply) if reply.kind() == Ok(ReplyKind::ParametersSet) => {
                    // As applied: the request's own values are what the plant set. They stand
                    // from now on: the monitor takes the plant's acknowledgements of them as it
                    // drains, which may come after the answer to a later request (a refused one
                    // would then read the values from before).
                    stand(&values, &tunables, &parameters);
                    return responder.respond(parameters);
                }
                Ok(reply) => tell(&format!("a live set was refused: {}", reply.message())),
                Err(why) => tell(&format!("a live set got no answer: {why}")),
            }
            responder.respond(current(&values, &tunables, &names));
        };
        let jobs = self.jobs.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Err(mpsc::SendError(Job::Set(_, done))) = jobs.send(Job::Set(Box::new(request), Box::new(done))) {
            done(Err("the live view is closing".into()));
        }
    }
}

/// `applied` (parameters a set request set, as the plant acknowledged them) into `values`.
fn stand(values: &Mutex<ControllerConfig>, tunables: &[Tunable], applied: &[Parameter]) {
    let mut values = values.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    for parameter in applied {
        let value = match &parameter.value {
            Some(ParameterValue::Float64(v)) => *v,
            Some(ParameterValue::Integer(v)) => *v as f64,
            _ => continue,
        };
        if let Some(index) = tunables.iter().position(|t| t.key == parameter.name) {
            retune_one(&mut values, index, value);
        }
    }
}

/// Tunable `index` of `values` set to `value`.
fn retune_one(values: &mut ControllerConfig, index: usize, value: f64) {
    let mut single = [0.0; controller::MAX_TUNABLE];
    single[index] = value;
    values.retune(1 << index, &single);
}

/// The values of `names` (every parameter when empty) as they stand in `values`.
fn current(values: &Mutex<ControllerConfig>, tunables: &[Tunable], names: &[String]) -> Vec<Parameter> {
    let values = values.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let asked = |key: &str| names.is_empty() || names.iter().any(|n| n == key);
    (0..tunables.len())
        .filter(|&i| asked(&tunables[i].key))
        .filter_map(|i| Some(Parameter::float64(tunables[i].key.to_string(), values.tunable(i)?)))
        .collect()
}

struct SwapService {
    jobs: Mutex<mpsc::Sender<Job>>,
}

impl foxglove::websocket::service::Handler for SwapService {
    fn call(&self, request: Request, responder: Responder) {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct SwapCall {
            to: Option<String>,
            #[serde(default)]
            exec: Vec<String>,
        }
        let call: SwapCall = match serde_json::from_slice(request.payload()) {
            Ok(call) => call,
            Err(error) => {
                return responder.respond_err(format!("a swap call is {{\"to\": LAW}} or {{\"exec\": [PATH, ARGS...]}}: {error}"))
            }
        };
        let law = match (call.to.as_deref(), call.exec.is_empty()) {
            (Some(law), true) if LawKind::parse(law).is_some() => law.to_string(),
            (Some(law), true) => return responder.respond_err(format!("{law:?} is not a controller: expected {}", LawKind::ALLOWED)),
            (None, false) => String::new(),
            _ => return responder.respond_err("a swap call names a law (\"to\") or an executable (\"exec\"), one of them".into()),
        };
        let request = match SwapRequest::new(request_id(), &law, "", &call.exec) {
            Ok(request) => request,
            Err(error) => return responder.respond_err(error.to_string()),
        };
        let done = move |reply: Result<SwapReply, String>| match reply {
            Ok(reply) => {
                let outcome = reply.kind().map_or("unknown", |k| k.description());
                let answer = serde_json::json!({
                    "outcome": outcome,
                    "generation": reply.generation,
                    "tick": reply.tick,
                    "message": reply.message(),
                });
                responder.respond_ok(answer.to_string());
            }
            Err(why) => responder.respond_err(why),
        };
        let jobs = self.jobs.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Err(mpsc::SendError(Job::Swap(_, done))) = jobs.send(Job::Swap(Box::new(request), Box::new(done))) {
            done(Err("the live view is closing".into()));
        }
    }
}

/// The `fault` and `stop` services: the call's text, sent as a `kestrel fault` / `kestrel stop`;
/// answered with what the supervisor did, or its refusal as the call's error.
struct OperateService {
    operation: Operation,
    jobs: Mutex<mpsc::Sender<Job>>,
}

impl foxglove::websocket::service::Handler for OperateService {
    fn call(&self, request: Request, responder: Responder) {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Call {
            fault: Option<String>,
        }
        // A stop takes nothing: an empty payload is `{}`.
        let payload = if request.payload().is_empty() { b"{}".as_slice() } else { request.payload() };
        let text = match (self.operation, serde_json::from_slice::<Call>(payload)) {
            (Operation::Fault, Ok(Call { fault: Some(fault) })) => fault,
            (Operation::Stop, Ok(Call { fault: None })) => String::new(),
            (Operation::Fault, _) => {
                return responder.respond_err("a fault call is {\"fault\": \"ACTION:ROLE[:DURATION]\"}, as `kestrel fault` takes it".into())
            }
            (Operation::Stop, _) => return responder.respond_err("a stop call is {}".into()),
        };
        let request = match OperateRequest::new(request_id(), self.operation, &text) {
            Ok(request) => request,
            Err(error) => return responder.respond_err(error.to_string()),
        };
        let done = move |reply: Result<SwapReply, String>| match reply {
            Ok(reply) if matches!(reply.kind(), Ok(ReplyKind::Stopping | ReplyKind::FaultInjected)) => {
                let outcome = reply.kind().map_or("unknown", |k| k.description());
                let answer = serde_json::json!({"outcome": outcome, "tick": reply.tick, "message": reply.message()});
                responder.respond_ok(answer.to_string());
            }
            Ok(reply) => responder.respond_err(format!("nothing was done: {}", reply.message())),
            Err(why) => responder.respond_err(why),
        };
        let jobs = self.jobs.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Err(mpsc::SendError(job)) = jobs.send(Job::Operate(Box::new(request), Box::new(done))) {
            (job.done())(Err("the live view is closing".into()));
        }
    }
}

/// One line on the monitor's stderr, which the supervisor shows.
fn tell(text: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr(), "kestrel monitor: {text}");
}

/// The requester thread: each job's request sent to the supervisor, its final reply awaited,
/// until the live view closes.
fn requester(run_id: &str, queue: &mpsc::Receiver<Job>) {
    let node = match Namespace::new(run_id).and_then(|namespace| namespace.node("monitor-live-control")) {
        Ok(node) => node,
        Err(error) => {
            for job in queue.iter() {
                (job.done())(Err(format!("the live view cannot reach the supervisor: {error}")));
            }
            return;
        }
    };
    for job in queue.iter() {
        match job {
            Job::Set(request, done) => done(ask(&node, run_id, &SET_REQUEST, &SET_REPLY, *request, request.request_id, SET_TIMEOUT)),
            Job::Swap(request, done) => done(ask(&node, run_id, &SWAP_REQUEST, &SWAP_REPLY, *request, request.request_id, SWAP_TIMEOUT)),
            Job::Operate(request, done) => {
                done(ask(&node, run_id, &OPERATE_REQUEST, &OPERATE_REPLY, *request, request.request_id, OPERATE_TIMEOUT))
            }
        }
    }
}

/// Send `request` on `channel` and wait `timeout` for its final reply on `replies`.
fn ask<R: bytemuck::Pod + std::fmt::Debug>(
    node: &runtime::channel::Node,
    run_id: &str,
    channel: &runtime::channel::Channel<R>,
    replies: &runtime::channel::Channel<SwapReply>,
    request: R,
    id: u64,
    timeout: Duration,
) -> Result<SwapReply, String> {
    runtime::request::ask(node, run_id, channel, replies, request, id, Instant::now() + timeout, |_| {}).map_err(|error| match error {
        AskError::TimedOut => format!("no answer within {} s", timeout.as_secs()),
        error => error.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A set the plant acknowledged stands as soon as it is answered: a request answered after it
    /// (a refused one, say) reads its value, whether or not the monitor has taken the plant's
    /// acknowledgement yet.
    #[test]
    fn an_answered_set_stands_before_the_monitor_takes_its_acknowledgement() {
        let config = ControllerConfig::default();
        let tunables: Vec<Tunable> = config.tunables();
        let values = Mutex::new(config);
        let name = "controller.pd.kp_z".to_string();
        let before = current(&values, &tunables, std::slice::from_ref(&name));
        assert_eq!(before, [Parameter::float64(name.clone(), 150.0)], "the default kp_z");
        stand(&values, &tunables, &[Parameter::float64(name.clone(), 30.5)]);
        assert_eq!(current(&values, &tunables, std::slice::from_ref(&name)), [Parameter::float64(name, 30.5)]);
    }
}
