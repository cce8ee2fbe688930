# Scale on CPU: inference is CPU-bound, so utilisation tracks load closely. See
# examples/hpa-queue-time.yaml to scale on queueing delay instead.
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
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Percent
          value: 100
          periodSeconds: 30
    scaleDown:
      # Batch jobs come in waves; do not give pods back between two of them.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
