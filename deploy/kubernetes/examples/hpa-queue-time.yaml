# Scale on queueing delay instead of CPU: the mean seconds a cloud waits for the model, per pod,
# served to the HPA by prometheus-adapter (rules in prometheus-adapter-rules.yaml). Use it in
# place of ../hpa.yaml (two HPAs must not target one Deployment).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: usip
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: usip
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Pods
      pods:
        metric:
          name: usip_queue_seconds
        target:
          type: AverageValue
          # 50 ms of queueing: about one batch ahead of each cloud.
          averageValue: 50m
