# No cluster IP: DNS answers with every ready pod's address, and `usip client` (or any gRPC
# client with round_robin) opens one HTTP/2 connection to each and balances the streams.
apiVersion: v1
kind: Service
metadata:
  name: usip-grpc
  labels:
    app.kubernetes.io/name: usip
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: usip
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
