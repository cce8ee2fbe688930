# prometheus-adapter configuration (merge into its ConfigMap, or pass `rules.custom` to its Helm
# chart): exposes usip_queue_seconds per pod as a custom metric from the server's histogram
# usip_queue_duration_seconds (scraped from :8080/metrics).
apiVersion: v1
kind: ConfigMap
metadata:
  name: adapter-config
  namespace: monitoring
data:
  config.yaml: |
    rules:
      - seriesQuery: 'usip_queue_duration_seconds_count{namespace!="",pod!=""}'
        resources:
          overrides:
            namespace: {resource: "namespace"}
            pod: {resource: "pod"}
        name:
          matches: "^usip_queue_duration_seconds_count$"
          as: "usip_queue_seconds"
        metricsQuery: |
          sum(rate(usip_queue_duration_seconds_sum{<<.LabelMatchers>>}[2m])) by (<<.GroupBy>>)
          /
          clamp_min(sum(rate(usip_queue_duration_seconds_count{<<.LabelMatchers>>}[2m])) by (<<.GroupBy>>), 1e-9)
