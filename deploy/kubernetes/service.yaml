# HTTP (REST API, /metrics) through kube-proxy: HTTP/1.1 requests spread per connection, which
# is fine for short requests. gRPC clients should use usip-grpc (service-headless.yaml).
apiVersion: v1
kind: Service
metadata:
  name: usip
  labels:
    app.kubernetes.io/name: usip
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: usip
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
