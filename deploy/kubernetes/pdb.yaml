# Node drains take one replica at a time; each drains its in-flight work before it goes.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: usip
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: usip
