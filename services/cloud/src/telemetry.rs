//! Logs and traces of the binary: log lines on stderr (`text`, coloured only when stderr is
//! a terminal, or one JSON object a line), filtered by `RUST_LOG` (default `info`); with the
//! cargo feature `otel` and an OTLP endpoint, spans are also exported over OTLP/HTTP.
//!
//! Request spans carry the method, the first characters of the path and the request id
//! (`server::request_span`); headers, and so bearer tokens, are never recorded.

use std::io::IsTerminal;

use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

use crate::config::LogFormat;

/// Keeps the trace exporter alive; dropping it flushes pending spans.
pub struct TelemetryGuard {
    #[cfg(feature = "otel")]
    provider: Option<opentelemetry_sdk::trace::SdkTracerProvider>,
}

impl Drop for TelemetryGuard {
    fn drop(&mut self) {
        #[cfg(feature = "otel")]
        if let Some(p) = self.provider.take() {
            let _ = p.shutdown();
        }
    }
}

type BoxedLayer = Box<dyn Layer<tracing_subscriber::Registry> + Send + Sync>;

/// Installs the global subscriber.
pub fn init(format: LogFormat, otlp_endpoint: Option<&str>) -> anyhow::Result<TelemetryGuard> {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let fmt: BoxedLayer = match format {
        LogFormat::Text => tracing_subscriber::fmt::layer()
            .with_writer(std::io::stderr)
            .with_ansi(std::io::stderr().is_terminal())
            .boxed(),
        LogFormat::Json => tracing_subscriber::fmt::layer()
            .json()
            .with_writer(std::io::stderr)
            .with_current_span(true)
            .boxed(),
    };
    // Every layer is boxed over the bare registry and installed as one `Vec` (so the optional
    // OpenTelemetry layer needs no second subscriber type).
    #[cfg_attr(not(feature = "otel"), allow(unused_mut))]
    let mut layers: Vec<BoxedLayer> = vec![fmt.with_filter(filter).boxed()];
    #[cfg(feature = "otel")]
    let provider = match otlp_endpoint {
        Some(endpoint) => {
            let (layer, provider) = otel_layer(endpoint)?;
            layers.push(layer);
            Some(provider)
        }
        None => None,
    };
    tracing_subscriber::registry().with(layers).try_init()?;
    #[cfg(not(feature = "otel"))]
    if let Some(endpoint) = otlp_endpoint {
        tracing::warn!(
            endpoint = %crate::error::echo(endpoint),
            "--otlp-endpoint is ignored: this build has no `otel` feature"
        );
    }
    Ok(TelemetryGuard {
        #[cfg(feature = "otel")]
        provider,
    })
}

#[cfg(feature = "otel")]
fn otel_layer(
    endpoint: &str,
) -> anyhow::Result<(BoxedLayer, opentelemetry_sdk::trace::SdkTracerProvider)> {
    use opentelemetry::trace::TracerProvider as _;
    use opentelemetry_otlp::WithExportConfig;

    let exporter = opentelemetry_otlp::SpanExporter::builder()
        .with_http()
        .with_endpoint(endpoint)
        .build()
        .map_err(|e| anyhow::anyhow!("--otlp-endpoint: {e}"))?;
    let provider = opentelemetry_sdk::trace::SdkTracerProvider::builder()
        .with_batch_exporter(exporter)
        .with_resource(
            opentelemetry_sdk::Resource::builder()
                .with_service_name("ems-cloud")
                .build(),
        )
        .build();
    let tracer = provider.tracer("ems-cloud");
    let layer = tracing_opentelemetry::layer()
        .with_tracer(tracer)
        .with_filter(EnvFilter::new("info"))
        .boxed();
    Ok((layer, provider))
}
